//! `render --attention` (Fig. 10) on a tiny trained checkpoint: the exported weights are the
//! actor's own `attention_map` of that agent and slot (re-played here independently with
//! `ActorPolicy`), they are weights (in [0, 1], each head summing to 1 over the PoIs in view or
//! all 0 with none), PoIs outside r_comm get exactly 0; the figure is valid SVG / PNG; a policy
//! that is not the run's is refused.

use acp_gpu::config::Config;
use acp_gpu::env::EnvBatch;
use acp_gpu::policy::learned::ActorPolicy;
use acp_gpu::policy::Policy;
use acp_gpu::report::attention::{load_attention, AttentionOptions};
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::OnceLock;

fn run(args: &[&str]) -> Output {
    let mut c = Command::new(env!("CARGO_BIN_EXE_acp-gpu"));
    c.env_remove("ACP_BACKEND");
    c.args(args).output().expect("run acp-gpu")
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

fn assert_user_error(o: &Output, needle: &str) {
    let e = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "stderr: {e}");
    assert!(!e.contains("panicked"), "panic: {e}");
    let lines: Vec<&str> = e.lines().filter(|l| l.starts_with("error")).collect();
    assert_eq!(lines.len(), 1, "one error line: {e}");
    assert!(lines[0].contains(needle), "`{needle}` not in: {e}");
}

/// (directory, actor, eval run of the actor, eval run of acs-first): trained once per test binary.
fn fixture() -> &'static (PathBuf, PathBuf, PathBuf, PathBuf) {
    static F: OnceLock<(PathBuf, PathBuf, PathBuf, PathBuf)> = OnceLock::new();
    F.get_or_init(|| {
        let d = std::env::temp_dir().join(format!("acp-attention-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        let tdir = d.join("train");
        // ci-small (3 UAVs, 25 PoIs, 32 slots) with the fast settings of tests/train_cli.rs.
        assert_ok(&run(&[
            "train",
            "--config",
            "configs/ci-small.toml",
            "--envs",
            "4",
            "--iterations",
            "2",
            "--set",
            "train.bc_max_epochs=2",
            "--set",
            "train.warmup_slots=64",
            "--set",
            "train.eval_every=2",
            "--set",
            "train.eval_episodes=2",
            "--set",
            "train.batch_slots=16",
            "--set",
            "train.updates_per_iter=2",
            "--set",
            "train.actor_delay_iters=1",
            "--set",
            "train.replay_bytes=4000000",
            "--seed",
            "0",
            "--out",
            s(&tdir),
            "--backend",
            "cpu",
        ]));
        let actor = tdir.join("best.safetensors");
        let eval = |policy: &str, name: &str| {
            let out = d.join(name);
            assert_ok(&run(&[
                "eval",
                "--config",
                "configs/ci-small.toml",
                "--policy",
                policy,
                "--episodes",
                "2",
                "--seed",
                "5",
                "--out",
                s(&out),
                "--backend",
                "cpu",
            ]));
            out
        };
        let learned = eval(s(&actor), "eval-actor");
        let acs = eval("acs-first", "eval-acs");
        (d, actor, learned, acs)
    })
}

#[test]
fn exported_weights_are_the_actors_own_and_are_masked_weights() {
    let (_, actor, run_dir, _) = fixture();
    let slots = [1u32, 16, 32];
    let (episode, uav) = (1usize, 2usize);
    let data = load_attention(
        run_dir,
        &AttentionOptions {
            policy: actor.clone(),
            episode,
            uav,
            slots: slots.to_vec(),
        },
    )
    .unwrap();
    assert_eq!(data.slots.iter().map(|s| s.t).collect::<Vec<_>>(), slots);

    // The independent re-play: config and seed of the episode from metrics.json, the actor
    // stepped slot by slot here, its attention map read after each chosen slot's forward pass.
    let m: serde_json::Value =
        serde_json::from_slice(&std::fs::read(run_dir.join("metrics.json")).unwrap()).unwrap();
    let cfg: Config = serde_json::from_value(m["config"].clone()).unwrap();
    let seed = m["episodes"][episode]["seed"].as_u64().unwrap();
    assert_eq!(seed, 6, "episode 1 of --seed 5");
    let (n, k) = (cfg.env.num_uavs as usize, cfg.env.num_pois as usize);
    let mut env = EnvBatch::new(&cfg, 1);
    env.reset(&[seed]);
    let mut pol = ActorPolicy::load(actor).unwrap();
    pol.bind(n, k).unwrap();
    pol.reset(&env);
    let mut actions = vec![0f32; n * 2];
    let b = uav - 1;
    let r_comm = cfg.env.comm_range_m;
    let mut outside_seen = 0;
    for t in 1..=cfg.env.slots {
        pol.act(&env, &mut actions);
        if let Some(si) = slots.iter().position(|&s| s == t) {
            let got = &data.slots[si];
            let want = pol
                .net()
                .unwrap()
                .attention_map(pol.workspace(), b)
                .unwrap();
            assert_eq!(got.heads, want.heads);
            assert_eq!(got.poi_heads, want.poi, "slot {t}: PoI weights");
            assert_eq!(got.uav_heads, want.uav, "slot {t}: UAV weights");
            let pos: Vec<[f32; 2]> = (0..n).map(|i| [env.x[i], env.y[i]]).collect();
            assert_eq!(got.positions, pos, "slot {t}: positions at the decision");
            let (ux, uy) = (env.x[b], env.y[b]);
            let in_view: Vec<bool> = (0..k)
                .map(|j| {
                    let (dx, dy) = (env.poi_x[j] - ux, env.poi_y[j] - uy);
                    dx * dx + dy * dy <= r_comm * r_comm
                })
                .collect();
            for h in 0..want.heads {
                let w = &got.poi_heads[h * k..(h + 1) * k];
                assert!(w.iter().all(|&x| (0.0..=1.0).contains(&x)), "{w:?}");
                let mut sum = 0f64;
                for j in 0..k {
                    if in_view[j] {
                        sum += w[j] as f64;
                    } else {
                        assert_eq!(w[j], 0.0, "slot {t}, head {h}: PoI {j} outside r_comm");
                        outside_seen += 1;
                    }
                }
                // f32 softmax over <= 25 entries: the sum is 1 up to a few ULPs.
                let expect = if in_view.iter().any(|&v| v) { 1.0 } else { 0.0 };
                assert!((sum - expect).abs() < 1e-5, "slot {t}, head {h}: sum {sum}");
            }
            for j in 0..k {
                let mean =
                    (0..want.heads).map(|h| want.poi[h * k + j]).sum::<f32>() / want.heads as f32;
                assert!((got.poi_mean[j] - mean).abs() <= 1e-7, "mean over heads");
            }
            assert_eq!(got.uav_mean[b], None);
            for (j, w) in got.uav_mean.iter().enumerate().filter(|(j, _)| *j != b) {
                let s = if j < b { j } else { j - 1 };
                let mean = (0..want.heads)
                    .map(|h| want.uav[h * (n - 1) + s])
                    .sum::<f32>()
                    / want.heads as f32;
                assert_eq!(*w, Some(mean), "UAV {j}");
            }
        }
        env.step(&actions);
    }
    // From the access-point corner, the far corner of the 500 m square is out of view: the
    // masking check above did check something.
    assert!(
        outside_seen > 0,
        "no PoI outside r_comm at the chosen slots"
    );
}

fn parse_svg(svg: &str) -> String {
    use quick_xml::events::Event;
    let mut r = quick_xml::Reader::from_str(svg);
    let mut text = String::new();
    let mut depth = 0i64;
    loop {
        match r.read_event().expect("well-formed SVG") {
            Event::Start(_) => depth += 1,
            Event::End(_) => depth -= 1,
            Event::Text(t) => {
                text.push_str(&t.into_inner());
                text.push(' ');
            }
            Event::Eof => break,
            _ => {}
        }
    }
    assert_eq!(depth, 0, "unclosed elements");
    text
}

#[test]
fn render_attention_writes_svg_and_png_and_refuses_a_wrong_policy() {
    let (d, actor, run_dir, acs_dir) = fixture();
    let svg = d.join("att.svg");
    let o = run(&[
        "render",
        s(run_dir),
        "--attention",
        "--policy",
        s(actor),
        "--uav",
        "3",
        "--slots",
        "1,32",
        "--out",
        s(&svg),
    ]);
    assert_ok(&o);
    let text = parse_svg(&std::fs::read_to_string(&svg).unwrap());
    for needle in [
        "mean over heads",
        "UAV 3",
        "t = 1 ",
        "t = 32 ",
        "r_comm = 500 m",
    ] {
        assert!(text.contains(needle), "`{needle}` not in {text}");
    }
    let png = d.join("att.png");
    assert_ok(&run(&[
        "render",
        s(run_dir),
        "--attention",
        "--policy",
        s(actor),
        "--out",
        s(&png),
    ]));
    let dec = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(&png).unwrap()));
    let mut reader = dec.read_info().expect("PNG header");
    let mut buf = vec![0; reader.output_buffer_size().expect("PNG size")];
    let info = reader.next_frame(&mut buf).expect("PNG data");
    assert_eq!(
        (info.width, info.height),
        (640, 700 + 12 + 24 * 4),
        "one panel (the last slot), the legend in one column of 4 rows"
    );

    // The actor did not produce the acs-first run: the re-play diverges and is refused.
    let o = run(&[
        "render",
        s(acs_dir),
        "--attention",
        "--policy",
        s(actor),
        "--out",
        s(&d.join("wrong.svg")),
    ]);
    assert_user_error(&o, "does not re-play the run");
    let o = run(&[
        "render",
        s(run_dir),
        "--attention",
        "--policy",
        s(actor),
        "--uav",
        "4",
        "--out",
        s(&d.join("x.svg")),
    ]);
    assert_user_error(&o, "--uav 4");
    // --attention needs the actor.
    let o = run(&[
        "render",
        s(run_dir),
        "--attention",
        "--out",
        s(&d.join("y.svg")),
    ]);
    assert_eq!(o.status.code(), Some(2));
}
