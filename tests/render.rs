//! `render` and `plot` end to end: a tiny `eval` run on configs/ci-small.toml becomes a Fig. 9
//! map, a hand-written log becomes Fig. 14 curves, both as SVG (parsed as XML with quick-xml, a
//! real parser, so well-formedness is checked, not guessed) and PNG (decoded with the `png` crate
//! that also encodes them). The map's data is checked against `eval`'s own metrics.json.

use acp_gpu::report::render::{load_map, RenderOptions};
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn run(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_acp-gpu"))
        .env_remove("ACP_BACKEND")
        .args(args)
        .output()
        .expect("run acp-gpu")
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("acp-render-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

fn assert_ok(o: &Output) {
    assert!(
        o.status.success(),
        "stdout: {}\nstderr: {}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
}

/// Exit 2, exactly one error line, containing `needle`, no panic.
fn assert_user_error(o: &Output, needle: &str) {
    let e = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "stderr: {e}");
    assert!(!e.contains("panicked"), "panic: {e}");
    let lines: Vec<&str> = e.lines().filter(|l| l.starts_with("error")).collect();
    assert_eq!(lines.len(), 1, "one error line: {e}");
    assert!(lines[0].contains(needle), "`{needle}` not in: {e}");
}

/// A tiny eval run: ci-small (3 UAVs, 25 PoIs, 32 slots), 2 episodes.
fn eval_run(name: &str, extra: &[&str]) -> PathBuf {
    let d = tmp(name);
    let mut args = vec![
        "eval",
        "--config",
        "configs/ci-small.toml",
        "--policy",
        "acs-first",
        "--episodes",
        "2",
        "--seed",
        "3",
        "--out",
        s(&d),
        "--backend",
        "cpu",
    ];
    args.extend_from_slice(extra);
    assert_ok(&run(&args));
    d
}

fn metrics(d: &Path) -> serde_json::Value {
    serde_json::from_slice(&std::fs::read(d.join("metrics.json")).unwrap()).unwrap()
}

/// Parses `svg` as XML to the end; returns (root element name, all text content, element count
/// by name).
fn parse_svg(svg: &str) -> (String, String, std::collections::HashMap<String, usize>) {
    use quick_xml::events::Event;
    let mut r = quick_xml::Reader::from_str(svg);
    let mut root = String::new();
    let mut text = String::new();
    let mut counts = std::collections::HashMap::new();
    // quick-xml checks that end tags match; open elements left at the end of input and a second
    // root are checked here.
    let (mut depth, mut roots) = (0usize, 0usize);
    loop {
        match r.read_event().expect("well-formed SVG") {
            ev @ (Event::Start(_) | Event::Empty(_)) => {
                let (e, start) = match ev {
                    Event::Start(e) => (e, true),
                    Event::Empty(e) => (e, false),
                    _ => unreachable!(),
                };
                let name = e.name().0.to_string();
                if depth == 0 {
                    roots += 1;
                    root = name.clone();
                }
                depth += start as usize;
                *counts.entry(name).or_insert(0) += 1;
            }
            Event::End(_) => depth -= 1,
            Event::Text(t) => {
                text.push_str(&t.into_inner());
                text.push(' ');
            }
            Event::Eof => break,
            _ => {}
        }
    }
    assert_eq!((depth, roots), (0, 1), "unclosed elements or several roots");
    (root, text, counts)
}

/// Decodes a PNG; returns (width, height, RGB(A) bytes, channels).
fn decode_png(path: &Path) -> (u32, u32, Vec<u8>, usize) {
    let dec = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(path).unwrap()));
    let mut reader = dec.read_info().expect("PNG header");
    let mut buf = vec![0; reader.output_buffer_size().expect("PNG size")];
    let info = reader.next_frame(&mut buf).expect("PNG data");
    buf.truncate(info.buffer_size());
    (info.width, info.height, buf, info.color_type.samples())
}

#[test]
fn map_data_agrees_with_eval_metrics() {
    let d = eval_run("data", &[]);
    let m = metrics(&d);
    for ep in 0..2 {
        let map = load_map(
            &d,
            &RenderOptions {
                episode: ep,
                slots: vec![1, 16, 32],
            },
        )
        .unwrap();
        assert_eq!(map.paths.len(), 3);
        assert!(map.paths.iter().all(|p| p.len() == 33), "start + 32 slots");
        // The mean of the normalised coverage times is the ACS (eq. 1-2): computed here from the
        // trajectory's n counts, there by the environment from its own coverage counters.
        let acs = map.coverage.iter().sum::<f32>() as f64 / map.coverage.len() as f64;
        let want = m["episodes"][ep]["acs"].as_f64().unwrap();
        assert!((acs - want).abs() < 1e-5, "episode {ep}: {acs} vs {want}");
        assert!(map.coverage.iter().all(|c| (0.0..=1.0).contains(c)));
        // Starts are in the access-point square of the config (start_spread_m = 100).
        for p in &map.paths {
            assert!(p[0][0] <= 100.0 && p[0][1] <= 100.0, "start {:?}", p[0]);
        }
        // The last point is the trajectory's final state.
        let traj = std::fs::read_to_string(d.join("trajectory.jsonl")).unwrap();
        let last: serde_json::Value =
            serde_json::from_str(traj.lines().nth(ep * 32 + 31).unwrap()).unwrap();
        assert_eq!(last["t"], 32);
        let x = last["uavs"][2]["x"].as_f64().unwrap() as f32;
        assert_eq!(map.paths[2][32][0], x);
    }
}

#[test]
fn map_pois_are_the_episodes_own_for_random_layouts() {
    let d = eval_run("uniform", &["--set", "env.layout=uniform"]);
    let m = metrics(&d);
    let e0 = load_map(
        &d,
        &RenderOptions {
            episode: 0,
            slots: vec![],
        },
    )
    .unwrap();
    let e1 = load_map(
        &d,
        &RenderOptions {
            episode: 1,
            slots: vec![],
        },
    )
    .unwrap();
    // metrics.json "pois" are episode 0's, as eval drew them.
    let pois: Vec<[f32; 2]> = m["pois"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| [p[0].as_f64().unwrap() as f32, p[1].as_f64().unwrap() as f32])
        .collect();
    assert_eq!(e0.pois, pois);
    assert_ne!(
        e1.pois, pois,
        "episode 1 has its own seed, hence its own layout"
    );
    assert_eq!(e0.circle_slots, vec![32], "default: the last slot");
}

#[test]
fn render_writes_valid_svg_and_png() {
    let d = eval_run("files", &[]);
    let m = metrics(&d);
    let svg = d.join("map.svg");
    let o = run(&["render", s(&d), "--out", s(&svg), "--slots", "1,16,32"]);
    assert_ok(&o);
    let text = std::fs::read_to_string(&svg).unwrap();
    let (root, words, counts) = parse_svg(&text);
    assert_eq!(root, "svg");
    // 25 PoIs drawn as filled circles plus their outlines, and more for marks.
    assert!(
        counts.get("circle").copied().unwrap_or(0) >= 50,
        "{counts:?}"
    );
    let acs = format!("ACS {:.3}", m["episodes"][0]["acs"].as_f64().unwrap());
    assert!(words.contains(&acs), "title with `{acs}` in: {words}");
    assert!(words.contains("fairness") && words.contains("UAV 3") && words.contains("start"));
    assert!(words.contains("t = 1, 16, 32"), "{words}");

    let png = d.join("map.png");
    assert_ok(&run(&["render", s(&d), "--out", s(&png), "--episode", "1"]));
    let (w, h, px, ch) = decode_png(&png);
    assert_eq!((w, h), (960, 820));
    let distinct: std::collections::HashSet<&[u8]> = px.chunks(ch).collect();
    assert!(
        distinct.len() > 50,
        "a real picture, not a blank canvas: {}",
        distinct.len()
    );
    // The darkest PoI blue of the colour bar is present.
    assert!(
        px.chunks(ch).any(|p| p[0] < 20 && p[1] < 60 && p[2] > 90),
        "no dark blue"
    );
}

#[test]
fn render_bad_input_is_a_one_line_error() {
    let d = eval_run("bad", &[]);
    let out = d.join("x.svg");
    assert_user_error(
        &run(&["render", s(&d.join("no-such-run")), "--out", s(&out)]),
        "does not exist",
    );
    assert_user_error(
        &run(&["render", s(&d), "--out", s(&d.join("x.jpg"))]),
        ".svg or .png",
    );
    assert_user_error(
        &run(&["render", s(&d), "--out", s(&out), "--episode", "2"]),
        "--episode 2",
    );
    assert_user_error(
        &run(&["render", s(&d), "--out", s(&out), "--slots", "0"]),
        "--slots 0",
    );
    assert_user_error(
        &run(&["render", s(&d), "--out", s(&out), "--slots", "33"]),
        "--slots 33",
    );
    let nt = eval_run("notraj", &["--no-trajectory"]);
    assert_user_error(&run(&["render", s(&nt), "--out", s(&out)]), "trajectory");
    std::fs::write(d.join("metrics.json"), "{ not json").unwrap();
    assert_user_error(&run(&["render", s(&d), "--out", s(&out)]), "metrics.json");
    assert!(!out.exists(), "no figure on error");
}

fn fake_log(d: &Path) -> PathBuf {
    let mut s = String::new();
    for i in 0..30 {
        s.push_str(&format!(
            "{{\"iteration\": {i}, \"phase\": \"pretrain\", \"losses/bc\": {}, \"charts/reward\": {}}}\n",
            1.0 / (1.0 + i as f64),
            -1.0 + i as f64 / 30.0
        ));
    }
    for i in 0..40 {
        s.push_str(&format!(
            "{{\"iteration\": {i}, \"phase\": \"rl\", \"charts/acs\": {}, \"charts/fairness\": {}, \"losses/critic\": {}, \"note\": \"text is ignored\"}}\n",
            0.4 + i as f64 / 100.0,
            0.5 + i as f64 / 100.0,
            2.0 / (1.0 + i as f64)
        ));
    }
    let p = d.join("log.jsonl");
    std::fs::write(&p, s).unwrap();
    p
}

#[test]
fn plot_groups_every_numeric_key() {
    let d = tmp("groups");
    let groups = acp_gpu::report::plot::read_log(&fake_log(&d)).unwrap();
    let got: Vec<(String, String, Vec<String>)> = groups
        .iter()
        .map(|g| {
            (
                g.phase.clone(),
                g.prefix.clone(),
                g.series.iter().map(|s| s.key.clone()).collect(),
            )
        })
        .collect();
    let v = |a: &str, b: &str, k: &[&str]| {
        (
            a.to_string(),
            b.to_string(),
            k.iter().map(|s| s.to_string()).collect::<Vec<_>>(),
        )
    };
    assert_eq!(
        got,
        vec![
            v("pretrain", "charts", &["charts/reward"]),
            v("pretrain", "losses", &["losses/bc"]),
            v("rl", "charts", &["charts/acs", "charts/fairness"]),
            v("rl", "losses", &["losses/critic"]),
        ]
    );
    let acs = &groups[2].series[0].points;
    assert_eq!(acs.len(), 40);
    assert_eq!(acs[10], (10.0, 0.5));
}

/// An RL log of 10 iterations, 64 env-steps each, evaluated every 2nd: eval ACS `base + i/100`.
fn seed_log(d: &Path, name: &str, base: f64) -> PathBuf {
    let mut s = String::from("{\"iteration\": 0, \"phase\": \"pretrain\", \"losses/bc\": 1.0}\n");
    for i in 0..10u32 {
        let mut line = format!(
            "{{\"iteration\": {i}, \"phase\": \"rl\", \"charts/env_steps\": {}, \"losses/value\": {}",
            64 * (i + 1),
            base * 10.0
        );
        if i % 2 == 1 {
            line.push_str(&format!(
                ", \"charts/eval_acs\": {}",
                base + i as f64 / 100.0
            ));
        }
        line.push_str("}\n");
        s.push_str(&line);
    }
    let p = d.join(name);
    std::fs::write(&p, s).unwrap();
    p
}

#[test]
fn plot_of_several_runs_draws_mean_and_std_against_env_steps() {
    let d = tmp("bands");
    let logs: Vec<PathBuf> = [0.3, 0.5, 0.7]
        .iter()
        .enumerate()
        .map(|(i, &b)| seed_log(&d, &format!("s{i}.jsonl"), b))
        .collect();
    let groups = acp_gpu::report::plot::read_runs(&logs).unwrap();
    let acs = groups
        .iter()
        .flat_map(|g| &g.series)
        .find(|s| s.key == "charts/eval_acs")
        .unwrap();
    // Iterations 1, 3, 5, 7, 9 at env-steps 128, 256, ...; mean of 0.3/0.5/0.7 (+ i/100) and
    // sample std sqrt(((-0.2)^2 + 0 + 0.2^2) / 2) = 0.2.
    assert_eq!(acs.points.len(), 5);
    let (x, m) = acs.points[1];
    assert_eq!(x, 256.0);
    assert!((m - 0.53).abs() < 1e-12, "{m}");
    assert!(acs
        .std
        .as_ref()
        .unwrap()
        .iter()
        .all(|sd| (sd - 0.2).abs() < 1e-12));
    // The pre-training lines and env-steps themselves are not curves.
    assert!(groups.iter().all(|g| g.phase == "rl"));
    assert!(!groups
        .iter()
        .flat_map(|g| &g.series)
        .any(|s| s.key == "charts/env_steps" || s.key == "losses/bc"));
    let svg = d.join("band.svg");
    let mut args = vec!["plot"];
    args.extend(logs.iter().map(|p| s(p)));
    args.extend(["--out", s(&svg)]);
    assert_ok(&run(&args));
    let text = std::fs::read_to_string(&svg).unwrap();
    assert!(
        text.contains("env-steps") && text.contains("<polygon"),
        "no band drawn"
    );
    // A sweep's results.csv is plotted alone.
    let csv = d.join("results.csv");
    std::fs::write(&csv, "method,seed,acs\n").unwrap();
    assert_user_error(
        &run(&["plot", s(&logs[0]), s(&csv), "--out", s(&svg)]),
        "one sweep",
    );
}

#[test]
fn plot_writes_valid_svg_and_png() {
    let d = tmp("plot");
    let log = fake_log(&d);
    let svg = d.join("curves.svg");
    assert_ok(&run(&["plot", s(&log), "--out", s(&svg)]));
    let (root, words, counts) = parse_svg(&std::fs::read_to_string(&svg).unwrap());
    assert_eq!(root, "svg");
    for key in [
        "losses/bc",
        "charts/reward",
        "charts/acs",
        "charts/fairness",
        "losses/critic",
    ] {
        assert!(words.contains(key), "panel for {key} in: {words}");
    }
    assert!(words.contains("pre-training") && words.contains("RL training"));
    assert!(!words.contains("note"), "non-numeric keys are not plotted");
    assert!(
        counts.get("polyline").copied().unwrap_or(0) >= 5,
        "{counts:?}"
    );
    let png = d.join("curves.png");
    assert_ok(&run(&["plot", s(&log), "--out", s(&png)]));
    let (w, h, px, ch) = decode_png(&png);
    // 4 rows (pretrain charts, pretrain losses, rl charts, rl losses), at most 2 panels a row.
    assert_eq!((w, h), (2 * 420, 40 + 4 * 290));
    let distinct: std::collections::HashSet<&[u8]> = px.chunks(ch).collect();
    assert!(distinct.len() > 20);
}

#[test]
fn plot_bad_input_is_a_one_line_error() {
    let d = tmp("plotbad");
    let out = d.join("c.svg");
    assert_user_error(
        &run(&["plot", s(&d.join("missing.jsonl")), "--out", s(&out)]),
        "missing.jsonl",
    );
    let bad = d.join("bad.jsonl");
    std::fs::write(&bad, "{\"iteration\": 1, \"charts/acs\": 0.5}\n{oops\n").unwrap();
    assert_user_error(&run(&["plot", s(&bad), "--out", s(&out)]), "line 2");
    let empty = d.join("empty.jsonl");
    std::fs::write(&empty, "{\"iteration\": 1, \"phase\": \"rl\"}\n").unwrap();
    assert_user_error(
        &run(&["plot", s(&empty), "--out", s(&out)]),
        "no numeric keys",
    );
    assert!(!out.exists());
}

#[test]
fn the_svg_check_rejects_malformed_xml() {
    // The checks above are only worth something if the parser refuses broken documents.
    for bad in ["<svg><g></svg>", "<svg><text>a</text>", "<svg a=\"1></svg>"] {
        let r = std::panic::catch_unwind(|| parse_svg(bad));
        assert!(r.is_err(), "accepted `{bad}`");
    }
    assert_eq!(parse_svg("<svg><g/></svg>").0, "svg");
}
