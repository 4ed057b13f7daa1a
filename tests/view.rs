//! `acp-gpu view` end to end on ci-small (3 UAVs, 25 PoIs, 32 slots): the page of an eval run
//! and its embedded data against `eval`'s own metrics.json and trajectory.jsonl, two runs side by
//! side, a train run played with its best policy (with attention), the dashboard `train` keeps
//! and the one `view --dashboard` builds from several runs, the GIF (decoded), and bad input
//! (exit 2, one error line). The page in a real browser: tests/view_browser.rs.

mod common;

use common::cli::{assert_user_error, ok, run, s, FAST};
use std::path::{Path, PathBuf};

fn tmp(name: &str) -> PathBuf {
    let d = common::cli::tmp("view", name);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// `eval` of `policy` on ci-small: `episodes` episodes from seed 3, into a fresh directory.
fn eval_run(name: &str, policy: &str, episodes: u32, extra: &[&str]) -> PathBuf {
    let d = tmp(name);
    common::cli::eval_small(policy, episodes, 3, &d, extra);
    d
}

fn json(p: &Path) -> serde_json::Value {
    serde_json::from_slice(&std::fs::read(p).unwrap()).unwrap()
}

/// The data embedded in a page (the JSON of `<script type="application/json" id="acp-data">`).
fn page_data(html: &str) -> serde_json::Value {
    let open = "<script type=\"application/json\" id=\"acp-data\">";
    let a = html.find(open).expect("data element") + open.len();
    let b = a + html[a..].find("</script>").expect("end of data");
    serde_json::from_str(&html[a..b]).expect("data is JSON")
}

/// No network: nothing is loaded from elsewhere.
fn assert_self_contained(html: &str) {
    for bad in [
        "http://",
        "https://",
        "<script src",
        "<link",
        "@import",
        "url(",
    ] {
        assert!(!html.contains(bad), "the page refers to `{bad}`");
    }
}

fn trajectory(d: &Path, episode: u64) -> Vec<serde_json::Value> {
    std::fs::read_to_string(d.join("trajectory.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap())
        .filter(|v| v["episode"] == episode)
        .collect()
}

#[test]
fn the_page_of_an_eval_run_holds_its_episode() {
    let d = eval_run("eval", "acs-first", 2, &[]);
    let o = ok(&run(&["view", s(&d), "--episode", "1"]));
    assert!(o.contains("wrote"), "{o}");
    let html = std::fs::read_to_string(d.join("view.html")).unwrap();
    assert_self_contained(&html);
    let data = page_data(&html);
    let p = &data["panels"][0];
    let m = json(&d.join("metrics.json"));
    let ep = &m["episodes"][1];
    let (n, k, t) = (3usize, 25usize, 32usize);
    assert_eq!(p["n"], n);
    assert_eq!(p["k"], k);
    assert_eq!(p["slots"], t);
    assert_eq!(p["seed"], ep["seed"]);
    assert_eq!(
        &p["summary"], ep,
        "the summary is the episode's entry of metrics.json"
    );
    // The last slot's ACS and fairness are metrics.json's, to the last digit.
    assert_eq!(p["acs"][t], ep["acs"]);
    assert_eq!(p["fairness"][t], ep["fairness"]);
    assert_eq!(p["acs"][0], 0.0);
    assert_eq!(p["mismatched_slots"], 0, "a CPU run re-derives exactly");
    // Positions: the start, then every slot of the trajectory, in 0.1 m.
    let traj = trajectory(&d, 1);
    assert_eq!(traj.len(), t);
    assert_eq!(p["pos"].as_array().unwrap().len(), t + 1);
    for (s, row) in traj.iter().enumerate() {
        for i in 0..n {
            let x = row["uavs"][i]["x"].as_f64().unwrap();
            let got = p["pos"][s + 1][2 * i].as_f64().unwrap() / 10.0;
            assert!(
                (got - x).abs() <= 0.05 + 1e-9,
                "slot {} UAV {i}: {got} vs {x}",
                s + 1
            );
        }
        // Each PoI's link group has n_tk UAVs.
        let groups: Vec<&str> = p["links"][s].as_str().unwrap().split(',').collect();
        assert_eq!(groups.len(), k);
        for (j, g) in groups.iter().enumerate() {
            assert_eq!(
                g.len() as u64,
                row["n"][j].as_u64().unwrap(),
                "slot {} PoI {j}",
                s + 1
            );
        }
        // The team reward is the sum of the UAVs' rewards.
        let r: f64 = row["rewards"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap())
            .sum();
        assert!((p["reward"][s + 1].as_f64().unwrap() - r).abs() < 1e-4);
    }
    // Border clamps and lost links per slot add up to the episode's counts.
    let (mut chi, mut lost) = (0u64, 0u64);
    for f in p["flags"].as_array().unwrap() {
        for c in f.as_str().unwrap().chars() {
            let v = c.to_digit(36).unwrap() as u64;
            chi += v & 1;
            lost += (v >> 1) & 1;
        }
    }
    assert_eq!(chi, ep["out_of_area"].as_u64().unwrap());
    assert_eq!(lost, ep["lost"].as_u64().unwrap());
    assert!(
        p["attention"].as_array().unwrap().is_empty(),
        "a baseline has no attention"
    );

    // --out elsewhere; episode 0 by default.
    let other = tmp("eval-out").join("page.html");
    ok(&run(&["view", s(&d), "--out", s(&other)]));
    let p0 = page_data(&std::fs::read_to_string(&other).unwrap());
    assert_eq!(p0["panels"][0]["acs"][t], m["episodes"][0]["acs"]);
}

#[test]
fn two_runs_side_by_side_share_one_page() {
    let a = eval_run("side-a", "acs-first", 1, &[]);
    let b = eval_run("side-b", "f-first", 1, &[]);
    let out = tmp("side").join("cmp.html");
    ok(&run(&["view", s(&a), s(&b), "--out", s(&out)]));
    let data = page_data(&std::fs::read_to_string(&out).unwrap());
    let panels = data["panels"].as_array().unwrap();
    assert_eq!(panels.len(), 2);
    for (p, d) in panels.iter().zip([&a, &b]) {
        let m = json(&d.join("metrics.json"));
        assert_eq!(p["policy"], m["policy"]);
        assert_eq!(p["acs"][32], m["episodes"][0]["acs"]);
    }
    // Default: RUN/compare.html in the first run.
    ok(&run(&["view", s(&a), s(&b)]));
    assert!(a.join("compare.html").is_file());
}

#[test]
fn a_train_run_plays_its_best_policy_with_attention_and_keeps_a_dashboard() {
    let runs: Vec<PathBuf> = (0..2)
        .map(|seed| {
            let d = common::cli::tmp("view", &format!("train-{seed}"));
            let mut a: Vec<String> = ["train", "--algo", "ppo", "--iterations", "4"]
                .map(String::from)
                .to_vec();
            a.extend(FAST.iter().map(|s| s.to_string()));
            a.extend([
                "--seed".into(),
                seed.to_string(),
                "--out".into(),
                s(&d).into(),
            ]);
            let args: Vec<&str> = a.iter().map(|s| s.as_str()).collect();
            ok(&run(&args));
            d
        })
        .collect();
    let t = &runs[0];
    // The trainer's dashboard, with the closing table's baselines.
    let dash = std::fs::read_to_string(t.join("dashboard.html")).unwrap();
    assert_self_contained(&dash);
    let dd = page_data(&dash);
    let keys: Vec<&str> = dd["curves"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c["key"].as_str().unwrap())
        .collect();
    assert!(keys.contains(&"charts/eval_acs"), "{keys:?}");
    let names: Vec<&str> = dd["baselines"]
        .as_array()
        .unwrap()
        .iter()
        .map(|b| b["name"].as_str().unwrap())
        .collect();
    // The default run trains behind the safety layer: the bare actor and every heuristic with
    // and without the layer.
    assert_eq!(
        names,
        [
            "trained-no-safety",
            "acs-first+safety",
            "acs-first",
            "f-first+safety",
            "f-first",
            "random+safety",
            "random"
        ]
    );
    // Each phase's evaluation curve is the log's.
    let log = common::cli::log_lines(t);
    let mut points = 0;
    for c in dd["curves"].as_array().unwrap() {
        if c["key"] != "charts/eval_acs" {
            continue;
        }
        let evals: Vec<f64> = log
            .iter()
            .filter(|l| l["phase"].as_str().unwrap_or("") == c["phase"])
            .filter_map(|l| l["charts/eval_acs"].as_f64())
            .collect();
        let ys: Vec<f64> = c["y"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap())
            .collect();
        assert_eq!(ys, evals, "phase {}", c["phase"]);
        points += ys.len();
    }
    let logged = log
        .iter()
        .filter(|l| l["charts/eval_acs"].is_number())
        .count();
    assert_eq!(points, logged, "every evaluation is on the page");

    // The page of a train run: best.safetensors played on the eval seed, with attention.
    let o = ok(&run(&["view", s(t)]));
    assert!(o.contains("with attention"), "{o}");
    let data = page_data(&std::fs::read_to_string(t.join("view.html")).unwrap());
    let p = &data["panels"][0];
    let played = json(&t.join("view-play/metrics.json"));
    assert_eq!(p["acs"][32], played["episodes"][0]["acs"]);
    let cfg = std::fs::read_to_string(t.join("config.toml")).unwrap();
    let eval_seed: u64 = cfg
        .lines()
        .find_map(|l| l.strip_prefix("eval_seed = "))
        .and_then(|v| v.trim().parse().ok())
        .expect("eval_seed in config.toml");
    assert_eq!(p["seed"], eval_seed);
    let att = p["attention"].as_array().unwrap();
    assert_eq!(att.len(), 3, "every UAV's attention");
    for a in att {
        assert_eq!(a["poi"].as_array().unwrap().len(), 32, "every slot");
        // Each slot's weights over the PoIs in range sum to ~1 (mean over heads of softmaxes;
        // thousandths rounded, small ones left out), or 0 when none is in range.
        for sl in a["poi"].as_array().unwrap() {
            let sum: u32 = sl
                .as_str()
                .unwrap()
                .split(' ')
                .filter(|x| !x.is_empty())
                .map(|x| x.split(':').nth(1).unwrap().parse::<u32>().unwrap())
                .sum();
            assert!(sum == 0 || (960..=1040).contains(&sum), "sum {sum}");
        }
    }
    // An eval run of the trained actor behind the safety layer: the attention re-play flies
    // behind it too (else it would not re-play the run and say so).
    let best = t.join("best.safetensors");
    let sd = tmp("safety");
    common::cli::eval_small(s(&best), 1, 9, &sd, &["--safety", "on"]);
    assert!(json(&sd.join("metrics.json"))["safety"].is_object());
    let o = ok(&run(&["view", s(&sd)]));
    assert!(o.contains("with attention"), "{o}");

    // --seed picks another episode.
    ok(&run(&[
        "view",
        s(t),
        "--seed",
        "77",
        "--out",
        s(&t.join("v77.html")),
    ]));
    let d77 = page_data(&std::fs::read_to_string(t.join("v77.html")).unwrap());
    assert_eq!(d77["panels"][0]["seed"], 77);

    // Several runs: mean ± std bands, the baselines on the first run's evaluation seeds.
    let out = t.join("bands.html");
    ok(&run(&[
        "view",
        s(&runs[0]),
        s(&runs[1]),
        "--dashboard",
        "--out",
        s(&out),
    ]));
    let bd = page_data(&std::fs::read_to_string(&out).unwrap());
    assert_eq!(bd["runs"].as_array().unwrap().len(), 2);
    let c = bd["curves"]
        .as_array()
        .unwrap()
        .iter()
        .find(|c| c["key"] == "charts/eval_acs")
        .expect("a band of the evaluation ACS");
    assert_eq!(
        c["std"].as_array().unwrap().len(),
        c["y"].as_array().unwrap().len()
    );
    assert_eq!(
        bd["baselines"], dd["baselines"],
        "the same baselines as the closing table"
    );
}

#[test]
fn the_gif_has_the_bounded_frames_of_the_episode() {
    let d = eval_run("gif", "acs-first", 1, &[]);
    let g = d.join("ep.gif");
    let o = ok(&run(&["view", s(&d), "--gif", s(&g), "--gif-frames", "10"]));
    assert!(o.contains("9 frames"), "{o}");
    let f = std::fs::File::open(&g).unwrap();
    let mut opts = gif::DecodeOptions::new();
    opts.set_color_output(gif::ColorOutput::RGBA);
    let mut dec = opts.read_info(f).unwrap();
    let (w, h) = (dec.width(), dec.height());
    assert_eq!((w, h), (480, 520));
    let mut frames = 0;
    let mut first: Option<Vec<u8>> = None;
    let mut changed = false;
    while let Some(fr) = dec.read_next_frame().unwrap() {
        frames += 1;
        let buf = fr.buffer.to_vec();
        match &first {
            None => first = Some(buf),
            Some(a) => changed |= *a != buf,
        }
    }
    // ceil(32 / 10) = 4: slots 0, 4, ..., 32.
    assert_eq!(frames, 9);
    assert!(changed, "the frames differ (the UAVs move)");
    assert_user_error(&run(&["view", s(&d), "--gif", s(&d.join("x.png"))]), ".gif");
    assert_user_error(
        &run(&["view", s(&d), "--gif", s(&g), "--gif-frames", "0"]),
        "--gif-frames 0",
    );
}

#[test]
fn bad_input_is_one_line_and_exit_2() {
    let d = eval_run("bad", "acs-first", 1, &[]);
    let missing = d.join("nope");
    assert_user_error(&run(&["view", s(&missing)]), "does not exist");
    let empty = tmp("empty");
    assert_user_error(&run(&["view", s(&empty)]), "neither an eval run");
    let nt = eval_run("notraj", "acs-first", 1, &["--no-trajectory"]);
    assert_user_error(&run(&["view", s(&nt)]), "trajectory");
    assert_user_error(&run(&["view", s(&d), "--episode", "1"]), "--episode 1");
    // A corrupt trajectory line.
    let c = eval_run("corrupt", "acs-first", 1, &[]);
    let text = std::fs::read_to_string(c.join("trajectory.jsonl")).unwrap();
    let mut lines: Vec<&str> = text.lines().collect();
    lines[5] = "{\"episode\": 0, \"t\": 6, \"uavs\": [";
    std::fs::write(c.join("trajectory.jsonl"), lines.join("\n")).unwrap();
    assert_user_error(&run(&["view", s(&c)]), "line 6");
    // A truncated one.
    std::fs::write(
        c.join("trajectory.jsonl"),
        text.lines().take(10).collect::<Vec<_>>().join("\n"),
    )
    .unwrap();
    assert_user_error(&run(&["view", s(&c)]), "10 of 32 slots");
    // A train run without its policy.
    let t = tmp("nopolicy");
    std::fs::copy("configs/ci-small.toml", t.join("config.toml")).unwrap();
    assert_user_error(&run(&["view", s(&t)]), "best.safetensors");
    // A missing or foreign attention policy.
    assert_user_error(
        &run(&["view", s(&d), "--policy", s(&d.join("none.safetensors"))]),
        "none.safetensors",
    );
    assert_user_error(&run(&["view", s(&t), "--dashboard"]), "no log.jsonl");
    let five: Vec<String> = (0..5).map(|_| s(&d).to_string()).collect();
    let mut a = vec!["view"];
    a.extend(five.iter().map(|s| s.as_str()));
    assert_user_error(&run(&a), "at most 4");
    assert!(!d.join("view.html").exists(), "no page on error");
}
