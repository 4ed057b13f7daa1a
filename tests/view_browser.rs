//! The `view` page in a real browser: headless Chromium loads `view.html#selftest` from disk (no
//! network), and the page's self-test (src/view/view.js) reports into `#selftest-result`: the
//! UAVs and PoIs drawn at slot 0, the ACS and fairness shown at the last slot, frames per second
//! over 120 full redraws, and every console error or uncaught exception. A screenshot of the last
//! slot is kept as a test artefact under `target/view-test/` (docs/VIEWER.md). The large episode
//! (N = 24, K = 400, 200 slots) is measured the same way and its numbers printed and written to
//! `target/view-test/large.json`.
//!
//! Without Chromium the tests print why and skip, unless `ACP_REQUIRE_BROWSER=1` (CI, set by
//! .ci/test.sh), where they fail.

mod common;

use common::cli::{ok, run, s};
use std::path::{Path, PathBuf};
use std::process::Command;

/// The browser: `ACP_CHROMIUM`, else the first of the usual names on PATH.
fn chromium(test: &str) -> Option<PathBuf> {
    let from_env = std::env::var_os("ACP_CHROMIUM").map(PathBuf::from);
    let found = from_env.or_else(|| {
        let path = std::env::var_os("PATH")?;
        ["chromium", "chromium-browser", "google-chrome", "chrome"]
            .iter()
            .flat_map(|n| std::env::split_paths(&path).map(move |d| d.join(n)))
            .find(|p| p.is_file())
    });
    if found.is_none() {
        let why = "no Chromium found (install Debian's `chromium` or set ACP_CHROMIUM)";
        if std::env::var("ACP_REQUIRE_BROWSER").as_deref() == Ok("1") {
            panic!("{test}: {why}, and ACP_REQUIRE_BROWSER=1");
        }
        eprintln!("{test}: skipped: {why}");
    }
    found
}

/// Where artefacts are kept: `target/view-test/`.
fn artefacts() -> PathBuf {
    let d = Path::new(env!("CARGO_MANIFEST_DIR")).join("target/view-test");
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// One browser at a time: the tests of this file run on parallel threads, and a frame rate
/// measured beside two other Chromiums would measure them.
static BROWSER: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// Runs headless Chromium on `url` with `args`, in a private profile; returns stdout.
fn browse(bin: &Path, url: &str, args: &[&str]) -> String {
    let _one = BROWSER.lock().unwrap_or_else(|e| e.into_inner());
    let profile = common::cli::tmp("view-chromium", &format!("{}", rand_suffix()));
    let o = Command::new("timeout")
        .arg("120")
        .arg(bin)
        .args([
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--disable-dev-shm-usage",
            "--disable-background-networking",
            "--disable-component-update",
            "--disable-sync",
            "--no-first-run",
            "--hide-scrollbars",
        ])
        .arg(format!("--user-data-dir={}", profile.display()))
        .args(args)
        .arg(url)
        .output()
        .expect("run chromium");
    let _ = std::fs::remove_dir_all(&profile);
    assert!(
        o.status.success(),
        "chromium failed ({:?}): {}",
        o.status,
        String::from_utf8_lossy(&o.stderr)
    );
    String::from_utf8_lossy(&o.stdout).to_string()
}

fn rand_suffix() -> u128 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_nanos()
}

fn file_url(p: &Path, hash: &str) -> String {
    format!(
        "file://{}#{hash}",
        std::fs::canonicalize(p).unwrap().display()
    )
}

/// The self-test's JSON from a dumped DOM (text content: `&`, `<`, `>` escaped).
fn selftest(dom: &str) -> serde_json::Value {
    let open = "<pre id=\"selftest-result\">";
    let a = dom
        .find(open)
        .unwrap_or_else(|| panic!("no visible self-test result in the DOM: {dom:.2000}"))
        + open.len();
    let b = a + dom[a..].find("</pre>").unwrap();
    let text = dom[a..b]
        .replace("&lt;", "<")
        .replace("&gt;", ">")
        .replace("&amp;", "&");
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("self-test JSON: {e}: {text}"))
}

/// One episode of `policy` (seed 5) on ci-small with the `--set`s.
fn eval(dir: &Path, policy: &str, sets: &[&str]) {
    let _ = std::fs::remove_dir_all(dir);
    let extra: Vec<&str> = sets.iter().flat_map(|x| ["--set", x]).collect();
    common::cli::eval_small(policy, 1, 5, dir, &extra);
}

/// Checks a self-test result against the run's metrics.json; returns it.
fn check(res: &serde_json::Value, run_dir: &Path, n: u64, k: u64, slots: u64) {
    let m: serde_json::Value =
        serde_json::from_slice(&std::fs::read(run_dir.join("metrics.json")).unwrap()).unwrap();
    let ep = &m["episodes"][0];
    assert_eq!(
        res["errors"],
        serde_json::json!([]),
        "console errors: {res}"
    );
    assert_eq!(res["slots"], slots);
    let s0 = &res["slot0"][0];
    assert_eq!(s0["slot"], "0");
    assert_eq!(s0["uavs"], n, "UAVs drawn at slot 0");
    assert_eq!(s0["pois"], k, "PoIs drawn at slot 0");
    let last = &res["last"][0];
    assert_eq!(last["slot"], slots.to_string());
    // The page shows metrics.json's numbers as written there (same digits).
    assert_eq!(last["acs"].as_str().unwrap(), ep["acs"].to_string());
    assert_eq!(
        last["fairness"].as_str().unwrap(),
        ep["fairness"].to_string()
    );
    let drawn = last["drawn_mean_coverage"].as_f64().unwrap();
    assert!(
        (drawn - ep["acs"].as_f64().unwrap()).abs() < 1e-6,
        "the PoI colours' mean c_k(T) {drawn} is the ACS"
    );
    assert_eq!(res["frames"], 120);
    assert_eq!(res["pixels_read"], true);
}

#[test]
fn the_page_plays_in_chromium_without_errors() {
    let Some(bin) = chromium("the_page_plays_in_chromium_without_errors") else {
        return;
    };
    let dir = common::cli::tmp("view-browser", "small");
    eval(&dir, "acs-first", &[]);
    ok(&run(&["view", s(&dir)]));
    let page = dir.join("view.html");
    let dom = browse(&bin, &file_url(&page, "selftest"), &["--dump-dom"]);
    let res = selftest(&dom);
    check(&res, &dir, 3, 25, 32);
    assert_eq!(res["attention"], serde_json::json!([false]));
    // The screenshot artefact, at the last slot.
    let shot = artefacts().join("view-small.png");
    let _ = std::fs::remove_file(&shot);
    browse(
        &bin,
        &file_url(&page, "t=last"),
        &[
            &format!("--screenshot={}", shot.display()),
            "--window-size=1280,900",
        ],
    );
    let dec = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(&shot).unwrap()));
    let info = dec.read_info().unwrap().info().clone();
    assert_eq!((info.width, info.height), (1280, 900));
    // Two runs side by side, synchronised.
    let b = common::cli::tmp("view-browser", "small-b");
    let _ = std::fs::remove_dir_all(&b);
    ok(&run(&[
        "eval",
        "--config",
        "configs/ci-small.toml",
        "--policy",
        "f-first",
        "--episodes",
        "1",
        "--seed",
        "5",
        "--out",
        s(&b),
        "--backend",
        "cpu",
    ]));
    let cmp = dir.join("compare.html");
    ok(&run(&["view", s(&dir), s(&b), "--out", s(&cmp)]));
    let res2 = selftest(&browse(&bin, &file_url(&cmp, "selftest"), &["--dump-dom"]));
    assert_eq!(res2["panels"], 2);
    assert_eq!(res2["errors"], serde_json::json!([]));
    for (i, d) in [&dir, &b].iter().enumerate() {
        let m: serde_json::Value =
            serde_json::from_slice(&std::fs::read(d.join("metrics.json")).unwrap()).unwrap();
        assert_eq!(
            res2["last"][i]["acs"].as_str().unwrap(),
            m["episodes"][0]["acs"].to_string()
        );
    }
    let shot2 = artefacts().join("view-compare.png");
    browse(
        &bin,
        &file_url(&cmp, "t=last"),
        &[
            &format!("--screenshot={}", shot2.display()),
            "--window-size=1900,900",
        ],
    );
    assert!(shot2.is_file());
}

#[test]
fn a_large_episode_stays_smooth() {
    let Some(bin) = chromium("a_large_episode_stays_smooth") else {
        return;
    };
    // N = 24, K = 400 (a 20 x 20 grid of 100 m cells), 200 slots; f-first spreads the UAVs
    // over the area (acs-first keeps them in the corner), so trails, circles and links fill it.
    let dir = common::cli::tmp("view-browser", "large");
    eval(
        &dir,
        "f-first",
        &[
            "env.num_uavs=24",
            "env.cells=20",
            "env.num_pois=400",
            "env.slots=200",
        ],
    );
    ok(&run(&["view", s(&dir)]));
    let page = dir.join("view.html");
    let bytes = std::fs::metadata(&page).unwrap().len();
    let res = selftest(&browse(&bin, &file_url(&page, "selftest"), &["--dump-dom"]));
    check(&res, &dir, 24, 400, 200);
    let fps = res["fps"].as_f64().unwrap();
    let report = serde_json::json!({
        "uavs": 24, "pois": 400, "slots": 200, "page_bytes": bytes,
        "frames": res["frames"], "seconds": res["seconds"], "fps": fps,
    });
    eprintln!("large episode: {report}");
    std::fs::write(artefacts().join("large.json"), report.to_string()).unwrap();
    browse(
        &bin,
        &file_url(&page, "t=last"),
        &[
            &format!(
                "--screenshot={}",
                artefacts().join("view-large.png").display()
            ),
            "--window-size=1280,900",
        ],
    );
    // Smooth: full redraws (map, trails of 24 UAVs, 400 PoIs and their links, four charts) at
    // an animation's rate on a 2-core CI machine (software rasterisation, --disable-gpu);
    // docs/VIEWER.md has the measured numbers.
    assert!(fps >= 15.0, "{fps:.1} frames/s");
    assert!(bytes < 2_000_000, "page of {bytes} bytes");
}

#[test]
fn a_train_run_shows_attention_and_its_dashboard() {
    let Some(bin) = chromium("a_train_run_shows_attention_and_its_dashboard") else {
        return;
    };
    let t = common::cli::tmp("view-browser", "train");
    let mut a = vec![
        "train",
        "--algo",
        "ppo",
        "--iterations",
        "4",
        "--out",
        s(&t),
    ];
    a.extend_from_slice(common::cli::FAST);
    ok(&run(&a));
    ok(&run(&["view", s(&t)]));
    let page = t.join("view.html");
    let res = selftest(&browse(&bin, &file_url(&page, "selftest"), &["--dump-dom"]));
    check(&res, &t.join("view-play"), 3, 25, 32);
    assert_eq!(res["attention"], serde_json::json!([true]));
    browse(
        &bin,
        &file_url(&page, "t=16"),
        &[
            &format!(
                "--screenshot={}",
                artefacts().join("view-attention.png").display()
            ),
            "--window-size=1280,900",
        ],
    );
    // The dashboard `train` wrote: every curve drawn, the baselines known at the end.
    let dash = t.join("dashboard.html");
    let d = selftest(&browse(&bin, &file_url(&dash, "selftest"), &["--dump-dom"]));
    assert_eq!(d["errors"], serde_json::json!([]), "{d}");
    assert!(d["curves"].as_u64().unwrap() > 0);
    assert_eq!(d["drawn"], d["curves"]);
    // The closing table's other rows (the default run trains behind the safety layer: the
    // bare actor, each heuristic with and without the layer).
    assert_eq!(d["baselines"], 7);
    browse(
        &bin,
        &file_url(&dash, ""),
        &[
            &format!(
                "--screenshot={}",
                artefacts().join("dashboard.png").display()
            ),
            "--window-size=1280,900",
        ],
    );
}
