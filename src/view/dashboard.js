// acp-gpu training dashboard: the log's curves (src/view/dashboard.rs reads log.jsonl), one
// chart per phase and key, the evaluation curves first, the baselines' evaluation as dashed
// lines, mean ± std bands for several runs. State for tests on `window.acpDashboard`.
(() => {
  const D = JSON.parse(document.getElementById("acp-data").textContent);
  const BASE = ["#d62728", "#2ca02c", "#7f7f7f", "#9467bd", "#8c564b"];
  const rank = (c) => (c.key.startsWith("charts/eval_") ? 0 : c.key.startsWith("charts/") ? 1 : 2);
  const curves = D.curves.slice().sort((a, b) => rank(a) - rank(b));
  const app = $("app");
  const header = el("header");
  header.appendChild(el("h1", {}, D.title));
  const info = el("div", { class: "legend" });
  info.append(`runs: ${D.runs.join(", ")} · x: ${D.x_label} · `,
    el("span", { id: "curve-count" }, String(curves.length)), " curves · baselines: ",
    el("span", { id: "baseline-count" }, String(D.baselines.length)),
    D.baselines.length ? ` (${D.baselines.map((b) => b.name).join(", ")}, dashed)` :
      " (drawn when the run's closing table is known)");
  header.appendChild(info);
  app.appendChild(header);
  const grid = el("main", { class: "grid" });
  app.appendChild(grid);
  const W = 380, H = 200, P = { l: 52, r: 10, t: 20, b: 26 };
  let drawn = 0;
  for (const c of curves) {
    const card = el("div", { class: "card" });
    const cv = el("canvas", { width: W, height: H });
    card.appendChild(cv);
    grid.appendChild(card);
    const g = cv.getContext("2d");
    const lines = D.baselines.filter((b) => c.key in b.values).map((b) => [b.name, b.values[c.key]]);
    const lo0 = [], hi0 = [];
    c.y.forEach((y, i) => { const s = c.std.length ? c.std[i] : 0; lo0.push(y - s); hi0.push(y + s); });
    let lo = Math.min(...lo0, ...lines.map((l) => l[1]));
    let hi = Math.max(...hi0, ...lines.map((l) => l[1]));
    if (!(hi - lo > 1e-12)) { lo -= 0.5; hi += 0.5; }
    const xlo = Math.min(...c.x), xhi = Math.max(...c.x, xlo + 1e-9);
    const X = (x) => P.l + (W - P.l - P.r) * ((x - xlo) / (xhi - xlo || 1));
    const Y = (y) => H - P.b - (H - P.t - P.b) * ((y - lo) / (hi - lo));
    g.fillStyle = "#fff"; g.fillRect(0, 0, W, H);
    g.strokeStyle = "#ccc"; g.strokeRect(P.l, P.t, W - P.l - P.r, H - P.t - P.b);
    g.fillStyle = "#222"; g.font = "12px sans-serif";
    g.fillText(`${c.phase ? c.phase + " · " : ""}${c.key}`, P.l, 13);
    g.font = "10px sans-serif";
    const f = (v) => (Math.abs(v) >= 1000 ? v.toExponential(2) : v.toPrecision(3));
    g.fillText(f(hi), 2, P.t + 8); g.fillText(f(lo), 2, H - P.b);
    g.fillText(f(xlo), P.l, H - 8); g.fillText(`${f(xhi)} ${D.x_label}`, W - P.r - 110, H - 8);
    if (c.std.length) {
      g.fillStyle = "rgba(31,119,180,0.2)"; g.beginPath();
      c.x.forEach((x, i) => (i ? g.lineTo(X(x), Y(hi0[i])) : g.moveTo(X(x), Y(hi0[i]))));
      for (let i = c.x.length - 1; i >= 0; i--) g.lineTo(X(c.x[i]), Y(lo0[i]));
      g.closePath(); g.fill();
    }
    g.strokeStyle = "#1f77b4"; g.lineWidth = 1.5; g.beginPath();
    c.x.forEach((x, i) => (i ? g.lineTo(X(x), Y(c.y[i])) : g.moveTo(X(x), Y(c.y[i]))));
    g.stroke();
    if (c.x.length === 1) { g.fillStyle = "#1f77b4"; g.beginPath(); g.arc(X(c.x[0]), Y(c.y[0]), 3, 0, 7); g.fill(); }
    lines.forEach(([name, v], i) => {
      g.strokeStyle = BASE[i % BASE.length]; g.setLineDash([5, 4]); g.lineWidth = 1.2;
      g.beginPath(); g.moveTo(P.l, Y(v)); g.lineTo(W - P.r, Y(v)); g.stroke(); g.setLineDash([]);
      g.fillStyle = BASE[i % BASE.length]; g.fillText(`${name} ${f(v)}`, W - P.r - 100, Y(v) - 3);
    });
    drawn++;
  }
  window.acpDashboard = { curves: curves.length, drawn, baselines: D.baselines.length,
    keys: curves.map((c) => c.key) };
  if (location.hash.includes("selftest")) {
    const out = $("selftest-result");
    out.textContent = JSON.stringify({ ...window.acpDashboard, errors: window.acpErrors.slice() });
    out.hidden = false;
  }
})();
