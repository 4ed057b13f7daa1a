// acp-gpu view: the episode player. Draws only: every number comes from the Rust side
// (src/view/episode.rs), decoded here from its compact form. Page state for tests is on
// `window.acpView`; key numbers are mirrored into elements with ids (panel 0: #acs, #fairness,
// #reward, #uav-count, #poi-count, #summary; panel i > 0: the same ids with the suffix -i).
(() => {
  const MAP = 560;
  const D = JSON.parse(document.getElementById("acp-data").textContent);
  const panels = D.panels.map(decode);
  const T = Math.max(...panels.map((p) => p.slots));
  const COLORS = ["#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2",
    "#7f7f7f", "#bcbd22", "#17becf"];
  const color = (i) => COLORS[i % COLORS.length];
  // Light to dark blue, as the Fig. 9 map's colour bar (src/report/render.rs `blues`).
  const BLUES = Array.from({ length: 101 }, (_, s) => {
    const c = s / 100, m = (a, b) => Math.round(a + (b - a) * c);
    return `rgb(${m(222, 8)},${m(235, 48)},${m(247, 107)})`;
  });
  const state = { slot: 0, playing: false, speed: 10, trails: true, comm: true, poiLinks: true,
    attention: true, attUav: 0 };
  const id = (name, i) => (i === 0 ? name : `${name}-${i}`);

  // ---- decoding ----
  function decode(p) {
    const { n, k, slots } = p;
    const cov = new Uint16Array((slots + 1) * k);
    const linkK = [], linkI = [];
    const flags = new Uint8Array(slots * n);
    const events = [];
    for (let t = 1; t <= slots; t++) {
      const groups = p.links[t - 1].split(",");
      const lk = [], li = [];
      for (let j = 0; j < k; j++) {
        const g = groups[j] || "";
        cov[t * k + j] = cov[(t - 1) * k + j] + (g.length > 0 ? 1 : 0);
        for (const ch of g) { lk.push(j); li.push(parseInt(ch, 36)); }
      }
      linkK.push(Int16Array.from(lk));
      linkI.push(Int16Array.from(li));
      for (let i = 0; i < n; i++) {
        const f = parseInt(p.flags[t - 1][i], 36);
        flags[(t - 1) * n + i] = f;
        if (f) events.push({ t, i, f });
      }
    }
    const att = p.attention.map((a) => ({
      poi: a.poi.map(pairs), uav: a.uav.map(pairs),
    }));
    return { ...p, cov, linkK, linkI, flags, events, att, scale: (MAP - 20) / p.side };
  }
  function pairs(s) {
    if (!s) return [];
    return s.split(" ").map((x) => {
      const [j, w] = x.split(":");
      return [parseInt(j, 36), Number(w) / 1000];
    });
  }

  // ---- DOM ----
  const app = $("app");
  const header = el("header");
  header.appendChild(el("h1", {}, document.title));
  const ctl = el("div", { class: "controls" });
  const play = el("button", { id: "play" }, "play");
  const scrub = el("input", { id: "scrub", type: "range", min: 0, max: T, value: 0, step: 1 });
  const slotTxt = el("span", {});
  slotTxt.append("slot ", el("b", { id: "slot" }, "0"), ` / ${T}`);
  const speed = el("select", { id: "speed" });
  for (const s of [1, 2, 5, 10, 20, 50]) {
    const o = el("option", { value: s }, `${s} slots/s`);
    if (s === state.speed) o.selected = true;
    speed.appendChild(o);
  }
  ctl.append(play, scrub, slotTxt, speed);
  const toggle = (key, label) => {
    const l = el("label");
    const c = el("input", { type: "checkbox", id: `opt-${key}` });
    c.checked = state[key];
    c.addEventListener("change", () => { state[key] = c.checked; draw(); });
    l.append(c, ` ${label}`);
    ctl.appendChild(l);
  };
  toggle("trails", "trails");
  toggle("comm", "r_comm + UAV links");
  toggle("poiLinks", "PoI links");
  if (panels.some((p) => p.att.length)) {
    toggle("attention", "attention of");
    const sel = el("select", { id: "att-uav" });
    const n = Math.max(...panels.map((p) => p.n));
    for (let i = 0; i < n; i++) sel.appendChild(el("option", { value: i }, `UAV ${i + 1}`));
    sel.addEventListener("change", () => { state.attUav = Number(sel.value); draw(); });
    ctl.appendChild(sel);
  }
  header.appendChild(ctl);
  app.appendChild(header);
  const main = el("main", { class: "panels" });
  app.appendChild(main);

  const CHARTS = [
    ["acs", "ACS(t)"], ["fairness", "fairness(t)"], ["reward", "team reward (eq. 8)"],
    ["energy", "energy left per UAV (kJ)"],
  ];
  const CW = 340, CH = 118;
  panels.forEach((p, pi) => {
    const sec = el("section", { class: "panel" });
    sec.appendChild(el("h2", {}, `${p.policy} · episode ${p.episode} · seed ${p.seed} · ${p.n} UAVs · ${p.k} PoIs · ${p.slots} slots`));
    const row = el("div", { class: "row" });
    const map = el("canvas", { class: "map", id: id("map", pi), width: MAP, height: MAP });
    row.appendChild(map);
    const side = el("div", { class: "side" });
    const stats = el("div", { class: "stats" });
    const stat = (name, label) => {
      const d = el("div");
      d.append(el("b", {}, label), el("span", { id: id(name, pi) }, ""));
      stats.appendChild(d);
    };
    stat("acs", "ACS"); stat("fairness", "fairness"); stat("reward", "reward");
    stat("uav-count", "UAVs"); stat("poi-count", "PoIs"); stat("events", "events");
    side.appendChild(stats);
    p.charts = {};
    for (const [key, label] of CHARTS) {
      const c = el("canvas", { width: CW, height: CH, id: id(`chart-${key}`, pi) });
      side.appendChild(c);
      p.charts[key] = { canvas: c, label, image: null };
    }
    row.appendChild(side);
    sec.appendChild(row);
    sec.appendChild(summary(p, pi));
    sec.appendChild(el("div", { class: "legend" },
      "PoIs: colour = c_k(t) (light never, dark always covered). UAVs: trails, dashed r_comm " +
      "circles, grey lines = UAV links within r_comm, thin coloured lines = active PoI links. " +
      "Orange ring/square = border clamp, red ring/cross = lost link (no UAV within r_comm), " +
      "black = battery ran out; rings at the current slot, small marks where it happened before."));
    main.appendChild(sec);
    p.map = map;
    p.ctx = map.getContext("2d");
  });

  function summary(p, pi) {
    const s = p.summary;
    const d = el("div", { class: "summary", id: id("summary", pi) });
    d.appendChild(el("b", {}, "episode summary (metrics.json)"));
    const tab = el("table");
    const used = s.energy_used_j || [];
    const mean = used.length ? used.reduce((a, b) => a + b, 0) / used.length : NaN;
    const rows = [
      ["ACS", s.acs], ["fairness", s.fairness], ["failed", s.failed ? "yes" : "no"],
      ["border clamps (UAV-slots)", s.out_of_area], ["lost links (UAV-slots)", s.lost],
      ["batteries run out", s.depleted], ["return", s["return"]],
      ["energy used (kJ/UAV, mean)", (mean / 1000).toFixed(1)],
    ];
    for (const [a, b] of rows) {
      const tr = el("tr");
      tr.append(el("td", {}, a), el("td", { "data-key": a }, String(b)));
      tab.appendChild(tr);
    }
    d.appendChild(tab);
    if (p.mismatched_slots > 0) {
      d.appendChild(el("div", { class: "warn" },
        `${p.mismatched_slots} slots re-derived on the CPU differ from the trajectory (a run evaluated on a GPU)`));
    }
    return d;
  }

  // ---- charts: the curve is drawn once into an image; each frame adds the cursor ----
  function chartRange(p, key) {
    if (key === "energy") {
      // From the lowest energy left (hJ) to the battery's capacity: a 1 kWh battery barely
      // drains in a short episode, and 0 .. E_max would draw flat lines.
      const lo = Math.min(...p.energy.map((e) => Math.min(...e))) / 10;
      const hi = p.e_max_j / 1000;
      return [Math.max(0, lo - 0.05 * (hi - lo)), hi];
    }
    const v = p[key];
    let lo = Math.min(...v), hi = Math.max(...v);
    if (key === "acs" || key === "fairness") { lo = Math.min(lo, 0); hi = Math.max(hi, 1); }
    if (hi - lo < 1e-9) { hi = lo + 1; }
    return [lo, hi];
  }
  const PAD = { l: 40, r: 8, t: 16, b: 14 };
  const cx = (t) => PAD.l + (CW - PAD.l - PAD.r) * (t / Math.max(T, 1));
  function cy(v, [lo, hi]) { return CH - PAD.b - (CH - PAD.t - PAD.b) * ((v - lo) / (hi - lo)); }
  function chartImage(p, key, label) {
    const c = document.createElement("canvas");
    c.width = CW; c.height = CH;
    const g = c.getContext("2d");
    const r = chartRange(p, key);
    g.fillStyle = "#fff"; g.fillRect(0, 0, CW, CH);
    g.strokeStyle = "#ccc"; g.strokeRect(PAD.l, PAD.t, CW - PAD.l - PAD.r, CH - PAD.t - PAD.b);
    g.fillStyle = "#333"; g.font = "11px sans-serif";
    g.fillText(label, PAD.l, 11);
    g.fillText(fmt(r[1]), 2, PAD.t + 8);
    g.fillText(fmt(r[0]), 2, CH - PAD.b);
    g.fillText(`t = ${T}`, CW - PAD.r - 40, CH - 2);
    const line = (vals, col) => {
      g.strokeStyle = col; g.lineWidth = 1.3; g.beginPath();
      vals.forEach((v, t) => { const x = cx(t), y = cy(v, r); if (t) g.lineTo(x, y); else g.moveTo(x, y); });
      g.stroke();
    };
    if (key === "energy") {
      for (let i = 0; i < p.n; i++) line(p.energy.map((e) => e[i] / 10), color(i));
    } else {
      line(p[key], "#1f3b73");
    }
    return c;
  }
  function fmt(v) {
    const a = Math.abs(v);
    return a >= 1000 ? v.toFixed(0) : a >= 10 ? v.toFixed(1) : v.toFixed(3);
  }
  function drawChart(p, key, t) {
    const ch = p.charts[key];
    if (!ch.image) ch.image = chartImage(p, key, ch.label);
    const g = ch.canvas.getContext("2d");
    g.drawImage(ch.image, 0, 0);
    const x = cx(t);
    g.strokeStyle = "#d62728"; g.lineWidth = 1;
    g.beginPath(); g.moveTo(x, PAD.t); g.lineTo(x, CH - PAD.b); g.stroke();
    if (key !== "energy") {
      const r = chartRange(p, key), y = cy(p[key][t], r);
      g.fillStyle = "#d62728"; g.beginPath(); g.arc(x, y, 3, 0, 7); g.fill();
      g.fillText(fmt(p[key][t]), Math.min(x + 4, CW - 48), Math.max(y - 4, PAD.t + 10));
    }
  }

  // ---- the map ----
  function drawMap(p, t) {
    const g = p.ctx, s = p.scale, n = p.n, k = p.k;
    const X = (v) => 10 + v * 0.1 * s, Y = (v) => MAP - 10 - v * 0.1 * s;
    g.fillStyle = "#fff"; g.fillRect(0, 0, MAP, MAP);
    g.strokeStyle = "#bbb"; g.lineWidth = 1; g.strokeRect(10, 10, MAP - 20, MAP - 20);
    // Circles of UAVs near the border stay inside the area's frame.
    g.save(); g.beginPath(); g.rect(2, 2, MAP - 4, MAP - 4); g.clip();
    const pos = p.pos[t];
    const ux = (i) => X(pos[2 * i]), uy = (i) => Y(pos[2 * i + 1]);
    // PoIs, coloured by c_k(t) = covered slots / t.
    const spacing = (MAP - 20) / Math.sqrt(k);
    const pr = Math.max(2, Math.min(7, spacing * 0.28));
    let pois = 0;
    for (let j = 0; j < k; j++) {
      const c = t > 0 ? p.cov[t * k + j] / t : 0;
      g.fillStyle = BLUES[Math.round(c * 100)];
      g.beginPath(); g.arc(X(p.pois[2 * j]), Y(p.pois[2 * j + 1]), pr, 0, 7); g.fill();
      pois++;
    }
    if (t > 0 && state.poiLinks) {
      const lk = p.linkK[t - 1], li = p.linkI[t - 1];
      g.lineWidth = 0.8;
      for (let a = 0; a < lk.length; a++) {
        g.strokeStyle = color(li[a]); g.globalAlpha = 0.45;
        g.beginPath(); g.moveTo(ux(li[a]), uy(li[a]));
        g.lineTo(X(p.pois[2 * lk[a]]), Y(p.pois[2 * lk[a] + 1])); g.stroke();
      }
      g.globalAlpha = 1;
    }
    // Attention of the selected UAV, for the decision taken at this state (that of slot t + 1;
    // at the last slot, that of slot T).
    let attText = null;
    if (state.attention && p.att.length && state.attUav < n) {
      const d = Math.min(t, p.slots - 1), a = p.att[state.attUav];
      let wmax = 1e-9;
      for (const [, w] of a.poi[d]) wmax = Math.max(wmax, w);
      g.strokeStyle = "#a50026";
      for (const [j, w] of a.poi[d]) {
        g.lineWidth = 1 + 3 * (w / wmax); g.globalAlpha = 0.25 + 0.75 * (w / wmax);
        g.beginPath(); g.arc(X(p.pois[2 * j]), Y(p.pois[2 * j + 1]), pr + 2 + 6 * Math.sqrt(w / wmax), 0, 7); g.stroke();
      }
      g.globalAlpha = 1;
      attText = a.uav[d];
    }
    if (state.trails) {
      g.lineWidth = 1.5;
      for (let i = 0; i < n; i++) {
        g.strokeStyle = color(i); g.globalAlpha = 0.75; g.beginPath();
        for (let s2 = 0; s2 <= t; s2++) {
          const q = p.pos[s2], x = X(q[2 * i]), y = Y(q[2 * i + 1]);
          if (s2) g.lineTo(x, y); else g.moveTo(x, y);
        }
        g.stroke();
      }
      g.globalAlpha = 1;
    }
    // Where border clamps and lost links happened before (small marks).
    for (const e of p.events) {
      if (e.t > t) break;
      const q = p.pos[e.t], x = X(q[2 * e.i]), y = Y(q[2 * e.i + 1]);
      if (e.f & 1) { g.fillStyle = "#ff8c00"; g.fillRect(x - 2.5, y - 2.5, 5, 5); }
      if (e.f & 2) {
        g.strokeStyle = "#dc0000"; g.lineWidth = 1.5; g.beginPath();
        g.moveTo(x - 3, y - 3); g.lineTo(x + 3, y + 3); g.moveTo(x + 3, y - 3); g.lineTo(x - 3, y + 3); g.stroke();
      }
    }
    if (state.comm) {
      if (t > 0) {
        const pl = p.uav_links[t - 1];
        g.strokeStyle = "#555"; g.lineWidth = 1.5; g.globalAlpha = 0.6;
        for (let a = 0; a < pl.length; a += 2) {
          g.beginPath(); g.moveTo(ux(pl[a]), uy(pl[a])); g.lineTo(ux(pl[a + 1]), uy(pl[a + 1])); g.stroke();
        }
        g.globalAlpha = 1;
      }
      g.setLineDash([4, 4]); g.lineWidth = 1;
      for (let i = 0; i < n; i++) {
        g.strokeStyle = color(i); g.globalAlpha = 0.45;
        g.beginPath(); g.arc(ux(i), uy(i), p.r_comm * s, 0, 7); g.stroke();
      }
      g.setLineDash([]); g.globalAlpha = 1;
    }
    let uavs = 0;
    const energy = p.energy[t];
    const attW = new Map(attText ? attText : []);
    g.font = "bold 10px sans-serif"; g.textAlign = "center"; g.textBaseline = "middle";
    for (let i = 0; i < n; i++) {
      const x = ux(i), y = uy(i), f = t > 0 ? p.flags[(t - 1) * n + i] : 0;
      if (f & 1) ring(g, x, y, 10, "#ff8c00");
      if (f & 2) ring(g, x, y, 13, "#dc0000");
      if (f & 4) ring(g, x, y, 16, "#000");
      const alive = energy[i] > 0;
      g.fillStyle = alive ? color(i) : "#fff";
      g.strokeStyle = alive ? "#000" : "#888";
      g.lineWidth = alive ? 0.8 : 2;
      g.beginPath(); g.arc(x, y, 7, 0, 7); g.fill(); g.stroke();
      g.fillStyle = alive ? "#fff" : "#888";
      g.fillText(String(i + 1), x, y + 0.5);
      if (state.attention && p.att.length) {
        if (i === state.attUav) ring(g, x, y, 19, "#a50026");
        else if (attW.has(i)) {
          g.fillStyle = "#a50026"; g.fillText(attW.get(i).toFixed(2), x, y - 14);
        }
      }
      uavs++;
    }
    g.restore();
    g.textAlign = "start"; g.textBaseline = "alphabetic";
    g.fillStyle = "#333"; g.font = "12px sans-serif";
    g.fillText(`t = ${t}`, 16, 26);
    return { uavs, pois };
  }
  function ring(g, x, y, r, col) {
    g.strokeStyle = col; g.lineWidth = 3; g.beginPath(); g.arc(x, y, r, 0, 7); g.stroke();
  }

  // ---- state ----
  function draw() {
    const t0 = state.slot;
    panels.forEach((p, pi) => {
      const t = Math.min(t0, p.slots);
      const c = drawMap(p, t);
      for (const [key] of CHARTS) drawChart(p, key, t);
      $(id("acs", pi)).textContent = String(p.acs[t]);
      $(id("fairness", pi)).textContent = String(p.fairness[t]);
      $(id("reward", pi)).textContent = String(p.reward[t]);
      $(id("uav-count", pi)).textContent = String(c.uavs);
      $(id("poi-count", pi)).textContent = String(c.pois);
      let clamp = 0, lost = 0, dep = 0;
      if (t > 0) {
        for (let i = 0; i < p.n; i++) {
          const f = p.flags[(t - 1) * p.n + i];
          clamp += f & 1; lost += (f >> 1) & 1; dep += (f >> 2) & 1;
        }
      }
      $(id("events", pi)).textContent = `${clamp} clamped, ${lost} lost, ${dep} out of battery`;
      p.drawn = c;
    });
    $("slot").textContent = String(t0);
    scrub.value = String(t0);
    view.slot = t0;
  }
  function setSlot(t) {
    state.slot = Math.max(0, Math.min(T, Math.round(t)));
    draw();
  }
  let last = null, acc = 0;
  function frame(now) {
    if (!state.playing) { last = null; return; }
    if (last !== null) acc += ((now - last) / 1000) * state.speed;
    last = now;
    if (acc >= 1) {
      const step = Math.floor(acc);
      acc -= step;
      setSlot(state.slot + step);
      if (state.slot >= T) { setPlaying(false); return; }
    }
    requestAnimationFrame(frame);
  }
  function setPlaying(on) {
    state.playing = on;
    play.textContent = on ? "pause" : "play";
    if (on) {
      if (state.slot >= T) setSlot(0);
      acc = 0; requestAnimationFrame(frame);
    }
  }
  play.addEventListener("click", () => setPlaying(!state.playing));
  scrub.addEventListener("input", () => { setPlaying(false); setSlot(Number(scrub.value)); });
  speed.addEventListener("change", () => { state.speed = Number(speed.value); });
  document.addEventListener("keydown", (e) => {
    if (e.key === " ") { e.preventDefault(); setPlaying(!state.playing); }
    if (e.key === "ArrowRight") setSlot(state.slot + 1);
    if (e.key === "ArrowLeft") setSlot(state.slot - 1);
  });

  const view = {
    slot: 0, slots: T, setSlot, state,
    panels: panels.map((p) => ({
      policy: p.policy, seed: p.seed, uavs: p.n, pois: p.k, slots: p.slots,
      acs: p.acs, fairness: p.fairness, reward: p.reward,
      drawn: () => p.drawn, attention: p.att.length > 0,
    })),
  };
  window.acpView = view;

  // ---- #selftest: slot 0, the last slot (dragging the scrubber), then 120 frames timed (each
  // a full redraw of every panel, rasterised: a pixel read-back forces the canvas to draw) ----
  function selftest() {
    const read = (name, pi) => $(id(name, pi)).textContent;
    const res = { slots: T, panels: panels.length, slot0: [], last: [],
      attention: panels.map((p) => p.att.length > 0) };
    // Through the scrubber, as a user drags it.
    const drag = (t) => { scrub.value = String(t); scrub.dispatchEvent(new Event("input")); };
    drag(0);
    res.slot0 = panels.map((p, pi) => ({ slot: $("slot").textContent,
      uavs: Number(read("uav-count", pi)), pois: Number(read("poi-count", pi)) }));
    drag(T);
    res.last = panels.map((p, pi) => {
      // The mean of the PoIs' c_k(T) as drawn, against the ACS the Rust side computed.
      let s = 0;
      for (let j = 0; j < p.k; j++) s += p.cov[p.slots * p.k + j] / p.slots;
      return { slot: $("slot").textContent, acs: read("acs", pi), fairness: read("fairness", pi),
        drawn_mean_coverage: s / p.k };
    });
    const frames = 120;
    const t0 = performance.now();
    let px = 0;
    for (let f = 0; f < frames; f++) {
      setSlot(f % (T + 1));
      for (const p of panels) px += p.ctx.getImageData(MAP >> 1, MAP >> 1, 1, 1).data[3];
    }
    const sec = (performance.now() - t0) / 1000;
    res.frames = frames;
    res.seconds = sec;
    res.fps = frames / sec;
    res.pixels_read = px > 0;
    setSlot(T);
    res.errors = window.acpErrors.slice();
    const out = $("selftest-result");
    out.textContent = JSON.stringify(res);
    out.hidden = false;
  }

  const m = /t=(\d+|last)/.exec(location.hash);
  setSlot(m ? (m[1] === "last" ? T : Number(m[1])) : 0);
  if (location.hash.includes("selftest")) selftest();
})();
