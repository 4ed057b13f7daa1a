//! Tests of the network module: gradients against central finite differences (f64
//! instantiation of the same code), the forward against a naive reference written from the
//! standard attention formulas, invariances, determinism, Adam worked by hand, checkpoints.

use super::checkpoint::{read_tensors, write_tensors};
use super::*;
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use std::path::PathBuf;

fn small_cfg(arch: Arch) -> NetConfig {
    NetConfig {
        arch,
        n_uavs: 3,
        pois: 5,
        d_model: 8,
        heads: 2,
        hidden: 6,
        log_std: true,
        nbr_actions: false,
    }
}

/// `o` with each neighbour token widened to 7 features, random "actions" in [-1, 1) appended
/// (a critic with `nbr_actions` reads them; padding slots too, so reading a masked one shows).
fn with_nbr_actions(o: &Obs<f64>, rng: &mut StdRng) -> Obs<f64> {
    let mut w = o.clone();
    w.nbr_dim = UAV_FEAT + ACT_DIM;
    w.nbr_feat = o
        .nbr_feat
        .chunks_exact(UAV_FEAT)
        .flat_map(|t| {
            let a = [rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0)];
            t.iter().copied().chain(a).collect::<Vec<_>>()
        })
        .collect();
    w
}

/// A batch of 2 envs x 3 UAVs with: agent 0 all masked, agent 1 exactly one valid entity of
/// each type, the others random masks.
fn small_obs(rng: &mut StdRng, n: usize, k: usize) -> Obs<f64> {
    let mut o = Obs::<f64>::random(2, n, k, 0.6, rng);
    let m = o.m;
    o.nbr_mask[..m].fill(0.0);
    o.poi_mask[..k].fill(0.0);
    o.nbr_mask[m..2 * m].fill(0.0);
    o.nbr_mask[m + 1] = 1.0;
    o.poi_mask[k..2 * k].fill(0.0);
    o.poi_mask[k + 3] = 1.0;
    // Spread the features so softmax weights are far from uniform.
    for v in o.nbr_feat.iter_mut().chain(o.poi_feat.iter_mut()) {
        *v = 4.0 * *v - 2.0;
    }
    o
}

fn tmp_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("acp-nn-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).expect("temp dir");
    d
}

/// Loss `sum_b w_b . out_b` for fixed random weights `w`.
fn loss(net: &Net, p: &[f64], obs: &Obs<f64>, act: Option<&[f64]>, w: &[f64]) -> f64 {
    let mut ws = Workspace::new();
    let out = net.forward(p, obs.view(), act, &mut ws).expect("forward");
    out.iter().zip(w).map(|(a, b)| a * b).sum()
}

/// `max |analytic - fd| / max |fd|` over a vector.
fn rel_err(ana: &[f64], fd: &[f64]) -> f64 {
    let scale = fd.iter().fold(0.0f64, |a, &b| a.max(b.abs()));
    assert!(
        scale > 0.0,
        "finite differences are all zero: test would be vacuous"
    );
    ana.iter()
        .zip(fd)
        .fold(0.0f64, |a, (x, y)| a.max((x - y).abs()))
        / scale
}

fn grad_check(arch: Arch, kind: NetKind) {
    grad_check_cfg(small_cfg(arch), kind);
}

fn grad_check_cfg(cfg: NetConfig, kind: NetKind) {
    let arch = cfg.arch;
    let net = Net::new(&cfg, kind, "net").expect("net");
    let mut rng = StdRng::seed_from_u64(42);
    let mut p: Vec<f64> = net.init_params(&mut rng);
    // Larger weights than the init make every nonlinearity matter.
    for v in &mut p {
        *v *= 2.0;
    }
    let mut obs = small_obs(&mut rng, cfg.n_uavs, cfg.pois);
    if cfg.nbr_actions {
        obs = with_nbr_actions(&obs, &mut rng);
    }
    let b = obs.envs * obs.n;
    let act: Vec<f64> = (0..b * net.act_in())
        .map(|_| rng.random_range(-1.0..1.0))
        .collect();
    let act = (net.act_in() > 0).then_some(act);
    let w: Vec<f64> = (0..b * net.out_dim())
        .map(|_| rng.random_range(-1.0..1.0))
        .collect();

    let mut ws = Workspace::new();
    let out = net
        .forward(&p, obs.view(), act.as_deref(), &mut ws)
        .expect("fwd");
    assert!(out.iter().all(|v| v.is_finite()));
    let mut g = vec![0.0; net.num_params()];
    let mut da = vec![0.0; b * net.act_in()];
    let want_da = net.act_in() > 0;
    net.backward(
        &p,
        obs.view(),
        act.as_deref(),
        &mut ws,
        &w,
        &mut g,
        want_da.then_some(&mut da[..]),
    )
    .expect("bwd");

    let h = 1e-6;
    let mut fd = vec![0.0; p.len()];
    for i in 0..p.len() {
        let keep = p[i];
        p[i] = keep + h;
        let lp = loss(&net, &p, &obs, act.as_deref(), &w);
        p[i] = keep - h;
        let lm = loss(&net, &p, &obs, act.as_deref(), &w);
        p[i] = keep;
        fd[i] = (lp - lm) / (2.0 * h);
    }
    let e = rel_err(&g, &fd);
    assert!(
        e < 1e-6,
        "{arch:?} {kind:?}: parameter gradient rel err {e}"
    );
    // Per tensor too, so a small tensor's error is not hidden by a large one's scale.
    for t in &net.table.entries {
        let r = t.range();
        let s = fd[r.clone()].iter().fold(0.0f64, |a, &b| a.max(b.abs()));
        if s > 1e-8 {
            let e = rel_err(&g[r.clone()], &fd[r]);
            assert!(e < 1e-6, "{}: rel err {e}", t.name);
        }
    }
    if let Some(mut a) = act {
        let mut fda = vec![0.0; a.len()];
        for i in 0..a.len() {
            let keep = a[i];
            a[i] = keep + h;
            let lp = loss(&net, &p, &obs, Some(&a), &w);
            a[i] = keep - h;
            let lm = loss(&net, &p, &obs, Some(&a), &w);
            a[i] = keep;
            fda[i] = (lp - lm) / (2.0 * h);
        }
        let e = rel_err(&da, &fda);
        assert!(e < 1e-6, "{arch:?} {kind:?}: dQ/da rel err {e}");
    }
}

#[test]
fn grad_actor_transformer() {
    grad_check(Arch::Transformer, NetKind::Actor);
}
#[test]
fn grad_critic_transformer() {
    grad_check(Arch::Transformer, NetKind::Critic);
}
#[test]
fn grad_value_transformer() {
    grad_check(Arch::Transformer, NetKind::Value);
}
#[test]
fn grad_actor_mlp() {
    grad_check(Arch::Mlp, NetKind::Actor);
}
#[test]
fn grad_critic_mlp() {
    grad_check(Arch::Mlp, NetKind::Critic);
}

/// A Q critic reading its neighbours' actions (7-feature neighbour tokens): its parameter and
/// own-action gradients against central differences, both encoders; its output moves with a
/// valid neighbour's action and not with a masked one's; the other kinds refuse the option.
#[test]
fn a_critic_reading_its_neighbours_actions() {
    for arch in [Arch::Transformer, Arch::Mlp] {
        let cfg = NetConfig {
            nbr_actions: true,
            log_std: false,
            ..small_cfg(arch)
        };
        grad_check_cfg(cfg.clone(), NetKind::Critic);
        let net = Net::new(&cfg, NetKind::Critic, "critic").expect("net");
        assert_eq!(
            net.table
                .get("critic.enc.uav.k.weight")
                .map(|e| e.shape.clone()),
            (arch == Arch::Transformer).then(|| vec![cfg.d_model, 7]),
        );
        let mut rng = StdRng::seed_from_u64(7);
        let p: Vec<f64> = net.init_params(&mut rng);
        let obs = with_nbr_actions(&small_obs(&mut rng, cfg.n_uavs, cfg.pois), &mut rng);
        let b = obs.envs * obs.n;
        let act: Vec<f64> = (0..2 * b).map(|i| (i as f64 * 0.37).sin()).collect();
        let q = |o: &Obs<f64>| {
            net.forward(&p, o.view(), Some(&act), &mut Workspace::new())
                .expect("forward")
                .to_vec()
        };
        let q0 = q(&obs);
        let m = obs.m;
        // Agent 1 has exactly one valid neighbour slot (1), agent 0 none (small_obs).
        for (slot, valid) in [(m + 1, true), (m, false), (1, false)] {
            let mut o = obs.clone();
            o.nbr_feat[slot * 7 + 5] += 0.5;
            let q1 = q(&o);
            let agent = slot / m;
            assert_eq!(
                q1[agent] != q0[agent],
                valid,
                "{arch:?}: neighbour slot {slot} (valid {valid}) moved Q by {}",
                q1[agent] - q0[agent]
            );
        }
        // The 5-feature observation is refused by name.
        let short = small_obs(&mut rng, cfg.n_uavs, cfg.pois);
        let err = net
            .forward(&p, short.view(), Some(&act), &mut Workspace::new())
            .unwrap_err()
            .to_string();
        assert!(err.contains("nbr_dim"), "{err}");
    }
    for kind in [NetKind::Actor, NetKind::Value] {
        let cfg = NetConfig {
            nbr_actions: true,
            ..small_cfg(Arch::Transformer)
        };
        assert!(Net::new(&cfg, kind, "x").is_err(), "{kind:?}");
    }
}

/// The transformer forward written naively from the standard formulas (per-entity keys and
/// values, dot-product scores, softmax over the valid entities), independent of the
/// entity-space evaluation in `attention.rs`.
fn naive_forward(net: &Net, p: &[f64], obs: &Obs<f64>, act: Option<&[f64]>, b: usize) -> Vec<f64> {
    let pre = &net.prefix;
    let lin = |name: &str, x: &[f64]| -> Vec<f64> {
        let w = net.table.get(&format!("{pre}.{name}.weight")).expect("w");
        let bias = net.table.get(&format!("{pre}.{name}.bias")).expect("b");
        let (o, i) = (w.shape[0], w.shape[1]);
        (0..o)
            .map(|r| {
                p[bias.offset + r] + (0..i).map(|c| p[w.offset + r * i + c] * x[c]).sum::<f64>()
            })
            .collect()
    };
    let cfg = &net.cfg;
    let (m, k, d, heads) = (obs.m, obs.k, cfg.d_model, cfg.heads);
    let dh = d / heads;
    let s = &obs.self_feat[b * 5..b * 5 + 5];
    let q = lin("enc.q", s);
    let mut z = lin("enc.self", s);
    let e = b / obs.n;
    type Ents<'a> = (&'a str, Vec<&'a [f64]>, &'a [f64]);
    let types: [Ents; 2] = [
        (
            "uav",
            (0..m)
                .map(|j| &obs.nbr_feat[(b * m + j) * 5..(b * m + j + 1) * 5])
                .collect(),
            &obs.nbr_mask[b * m..(b + 1) * m],
        ),
        (
            "poi",
            (0..k)
                .map(|j| &obs.poi_feat[(e * k + j) * 4..(e * k + j + 1) * 4])
                .collect(),
            &obs.poi_mask[b * k..(b + 1) * k],
        ),
    ];
    for (name, ents, mask) in types {
        let keys: Vec<Vec<f64>> = ents
            .iter()
            .map(|x| lin(&format!("enc.{name}.k"), x))
            .collect();
        let vals: Vec<Vec<f64>> = ents
            .iter()
            .map(|x| lin(&format!("enc.{name}.v"), x))
            .collect();
        let valid: Vec<usize> = (0..ents.len()).filter(|&j| mask[j] > 0.5).collect();
        if valid.is_empty() {
            z.extend(std::iter::repeat_n(0.0, d));
            continue;
        }
        let mut o = vec![0.0; d];
        for h in 0..heads {
            let r = h * dh..(h + 1) * dh;
            let sc: Vec<f64> = valid
                .iter()
                .map(|&j| r.clone().map(|c| q[c] * keys[j][c]).sum::<f64>() / (dh as f64).sqrt())
                .collect();
            let mx = sc.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
            let ex: Vec<f64> = sc.iter().map(|s| (s - mx).exp()).collect();
            let sum: f64 = ex.iter().sum();
            for (&j, w) in valid.iter().zip(&ex) {
                for c in r.clone() {
                    o[c] += w / sum * vals[j][c];
                }
            }
        }
        z.extend(lin(&format!("enc.{name}.o"), &o));
    }
    let mut x: Vec<f64> = z.iter().map(|v| v.max(0.0)).collect();
    if let Some(a) = act {
        x.extend_from_slice(&a[b * 2..b * 2 + 2]);
    }
    let h: Vec<f64> = lin("fc1", &x).iter().map(|v| v.max(0.0)).collect();
    let y = lin("fc2", &h);
    if net.kind == NetKind::Actor {
        y.iter().map(|v| v.tanh()).collect()
    } else {
        y
    }
}

#[test]
fn forward_matches_naive_standard_attention() {
    for kind in [NetKind::Actor, NetKind::Critic] {
        let cfg = small_cfg(Arch::Transformer);
        let net = Net::new(&cfg, kind, "x").expect("net");
        let mut rng = StdRng::seed_from_u64(5);
        let p: Vec<f64> = net.init_params(&mut rng);
        let obs = small_obs(&mut rng, cfg.n_uavs, cfg.pois);
        let b = obs.envs * obs.n;
        let act: Vec<f64> = (0..b * 2).map(|_| rng.random_range(-1.0..1.0)).collect();
        let a = (kind == NetKind::Critic).then_some(&act[..]);
        let mut ws = Workspace::new();
        let out = net
            .forward(&p, obs.view(), a, &mut ws)
            .expect("fwd")
            .to_vec();
        for bi in 0..b {
            let want = naive_forward(&net, &p, &obs, a, bi);
            for (o, w) in out[bi * net.out_dim()..(bi + 1) * net.out_dim()]
                .iter()
                .zip(&want)
            {
                // f64, different summation order only.
                assert!((o - w).abs() < 1e-12, "agent {bi}: {o} vs {w}");
            }
        }
    }
}

#[test]
fn attention_map_masked_zero_valid_sum_one() {
    let cfg = small_cfg(Arch::Transformer);
    let net = Net::actor(&cfg).expect("net");
    let mut rng = StdRng::seed_from_u64(9);
    let p: Vec<f64> = net.init_params(&mut rng);
    let obs = small_obs(&mut rng, cfg.n_uavs, cfg.pois);
    let mut ws = Workspace::new();
    net.forward(&p, obs.view(), None, &mut ws).expect("fwd");
    for b in 0..obs.envs * obs.n {
        let map = net.attention_map(&ws, b).expect("map");
        for (w, mask) in [
            (&map.uav, &obs.nbr_mask[b * obs.m..(b + 1) * obs.m]),
            (&map.poi, &obs.poi_mask[b * obs.k..(b + 1) * obs.k]),
        ] {
            let n = mask.len();
            for h in 0..map.heads {
                let wh = &w[h * n..(h + 1) * n];
                let any = mask.iter().any(|&v| v > 0.5);
                let sum: f64 = wh.iter().sum();
                assert!((sum - if any { 1.0 } else { 0.0 }).abs() < 1e-12);
                for (a, &mk) in wh.iter().zip(mask) {
                    if mk < 0.5 {
                        assert_eq!(*a, 0.0, "masked entity has weight");
                    }
                }
            }
        }
    }
    assert!(net.attention_map(&ws, 99).is_none());
}

fn outputs(net: &Net, p: &[f64], obs: &Obs<f64>) -> Vec<f64> {
    let mut ws = Workspace::new();
    net.forward(p, obs.view(), None, &mut ws)
        .expect("fwd")
        .to_vec()
}

#[test]
fn permutation_invariance() {
    let cfg = small_cfg(Arch::Transformer);
    let net = Net::actor(&cfg).expect("net");
    let mut rng = StdRng::seed_from_u64(3);
    let p: Vec<f64> = net.init_params(&mut rng);
    let obs = small_obs(&mut rng, cfg.n_uavs, cfg.pois);
    let base = outputs(&net, &p, &obs);
    let (m, k, n) = (obs.m, obs.k, obs.n);
    let mut sh = obs.clone();
    // Reverse the neighbour slots of every agent, rotate the PoIs of every env (the same
    // rotation for the features and the masks of all agents of that env).
    for b in 0..obs.envs * n {
        for j in 0..m {
            let src = m - 1 - j;
            sh.nbr_mask[b * m + j] = obs.nbr_mask[b * m + src];
            for f in 0..5 {
                sh.nbr_feat[(b * m + j) * 5 + f] = obs.nbr_feat[(b * m + src) * 5 + f];
            }
        }
        for j in 0..k {
            sh.poi_mask[b * k + j] = obs.poi_mask[b * k + (j + 2) % k];
        }
    }
    for e in 0..obs.envs {
        for j in 0..k {
            for f in 0..4 {
                sh.poi_feat[(e * k + j) * 4 + f] = obs.poi_feat[(e * k + (j + 2) % k) * 4 + f];
            }
        }
    }
    assert_ne!(sh.poi_feat, obs.poi_feat);
    let got = outputs(&net, &p, &sh);
    for (a, b) in base.iter().zip(&got) {
        assert!((a - b).abs() < 1e-12, "{a} vs {b}");
    }
}

#[test]
fn padding_and_masked_values_do_not_matter() {
    for arch in [Arch::Transformer, Arch::Mlp] {
        let cfg = small_cfg(arch);
        let net = Net::actor(&cfg).expect("net");
        let mut rng = StdRng::seed_from_u64(4);
        let p: Vec<f64> = net.init_params(&mut rng);
        let obs = small_obs(&mut rng, cfg.n_uavs, cfg.pois);
        let base = outputs(&net, &p, &obs);
        let mut junk = obs.clone();
        for (i, v) in junk.nbr_feat.iter_mut().enumerate() {
            if obs.nbr_mask[i / 5] < 0.5 {
                *v = 1e3;
            }
        }
        // PoI features are shared per env: scribble only on PoIs no agent of the env sees.
        for e in 0..obs.envs {
            for j in 0..obs.k {
                let seen = (0..obs.n).any(|i| obs.poi_mask[(e * obs.n + i) * obs.k + j] > 0.5);
                if !seen {
                    junk.poi_feat[(e * obs.k + j) * 4..(e * obs.k + j + 1) * 4].fill(-1e3);
                }
            }
        }
        assert_ne!(junk, obs);
        assert_eq!(base, outputs(&net, &p, &junk), "{arch:?}");
    }
    // Transformer parameters do not depend on K: more padded PoI slots, same outputs.
    let cfg = small_cfg(Arch::Transformer);
    let mut cfg8 = cfg.clone();
    cfg8.pois = 8;
    let net = Net::actor(&cfg).expect("net");
    let net8 = Net::actor(&cfg8).expect("net");
    assert_eq!(net.table, net8.table);
    let mut rng = StdRng::seed_from_u64(6);
    let p: Vec<f64> = net.init_params(&mut rng);
    let obs = small_obs(&mut rng, cfg.n_uavs, cfg.pois);
    let mut o8 = Obs::<f64>::random(obs.envs, obs.n, 8, 0.0, &mut rng);
    o8.self_feat.clone_from(&obs.self_feat);
    o8.nbr_feat.clone_from(&obs.nbr_feat);
    o8.nbr_mask.clone_from(&obs.nbr_mask);
    for e in 0..obs.envs {
        o8.poi_feat[e * 32..e * 32 + 20].copy_from_slice(&obs.poi_feat[e * 20..(e + 1) * 20]);
    }
    for b in 0..obs.envs * obs.n {
        o8.poi_mask[b * 8..b * 8 + 5].copy_from_slice(&obs.poi_mask[b * 5..(b + 1) * 5]);
    }
    let a = outputs(&net, &p, &obs);
    let b = outputs(&net8, &p, &o8);
    for (x, y) in a.iter().zip(&b) {
        assert!((x - y).abs() < 1e-12, "{x} vs {y}");
    }
}

#[test]
fn all_masked_agent_has_zero_attention_and_finite_output() {
    let cfg = small_cfg(Arch::Transformer);
    let net = Net::actor(&cfg).expect("net");
    let mut rng = StdRng::seed_from_u64(8);
    let p: Vec<f64> = net.init_params(&mut rng);
    let obs = Obs::<f64>::random(1, 3, 5, 0.0, &mut rng);
    let out = outputs(&net, &p, &obs);
    assert!(out.iter().all(|v| v.is_finite()));
    // Agent 0 by hand: z = relu(concat(W_s s + b_s, 0, 0)).
    let d = cfg.d_model;
    let ws_ = net.table.get("actor.enc.self.weight").expect("w");
    let bs = net.table.get("actor.enc.self.bias").expect("b");
    let mut z = vec![0.0; 3 * d];
    for (r, zr) in z.iter_mut().enumerate().take(d) {
        let v = p[bs.offset + r]
            + (0..5)
                .map(|c| p[ws_.offset + r * 5 + c] * obs.self_feat[c])
                .sum::<f64>();
        *zr = v.max(0.0);
    }
    let f1 = net.table.get("actor.fc1.weight").expect("w");
    let b1 = net.table.get("actor.fc1.bias").expect("b");
    let f2 = net.table.get("actor.fc2.weight").expect("w");
    let b2 = net.table.get("actor.fc2.bias").expect("b");
    let hid = cfg.hidden;
    let h: Vec<f64> = (0..hid)
        .map(|r| {
            (p[b1.offset + r]
                + (0..3 * d)
                    .map(|c| p[f1.offset + r * 3 * d + c] * z[c])
                    .sum::<f64>())
            .max(0.0)
        })
        .collect();
    for o in 0..2 {
        let y = (p[b2.offset + o]
            + (0..hid)
                .map(|c| p[f2.offset + o * hid + c] * h[c])
                .sum::<f64>())
        .tanh();
        assert!((y - out[o]).abs() < 1e-12);
    }
}

#[test]
fn gradients_are_bit_identical_across_thread_counts() {
    let cfg = NetConfig::paper(Arch::Transformer, 6, 100);
    let net = Net::critic(&cfg).expect("net");
    let mut rng = StdRng::seed_from_u64(1);
    let p: Vec<f32> = net.init_params(&mut rng);
    let obs = Obs::<f32>::random(37, 6, 100, 0.7, &mut rng); // 222 agents: partial last chunk
    let b = 37 * 6;
    let act: Vec<f32> = (0..b * 2).map(|_| rng.random_range(-1.0..1.0)).collect();
    let dq: Vec<f32> = (0..b).map(|_| rng.random_range(-1.0..1.0)).collect();
    let run = || {
        let mut ws = Workspace::new();
        let mut g = vec![0.0f32; net.num_params()];
        let mut da = vec![0.0f32; b * 2];
        net.forward(&p, obs.view(), Some(&act), &mut ws)
            .expect("fwd");
        net.backward(
            &p,
            obs.view(),
            Some(&act),
            &mut ws,
            &dq,
            &mut g,
            Some(&mut da),
        )
        .expect("bwd");
        (g, da)
    };
    let pool = |n| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(n)
            .build()
            .expect("pool")
    };
    let one = pool(1).install(run);
    let three = pool(3).install(run);
    assert!(one.0.iter().any(|&v| v != 0.0));
    let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    assert_eq!(bits(&one.0), bits(&three.0));
    assert_eq!(bits(&one.1), bits(&three.1));
}

#[test]
fn f32_gradients_close_to_f64() {
    // The f32 instantiation against the FD-checked f64 one on the paper sizes.
    let cfg = NetConfig::paper(Arch::Transformer, 6, 100);
    let net = Net::actor(&cfg).expect("net");
    let mut rng = StdRng::seed_from_u64(2);
    let p32: Vec<f32> = net.init_params(&mut rng);
    let p64: Vec<f64> = p32.iter().map(|&v| v as f64).collect();
    let o32 = Obs::<f32>::random(4, 6, 100, 0.5, &mut rng);
    let o64 = o32.cast::<f64>();
    let b = 24;
    let d32 = vec![1.0f32; b * 2];
    let d64 = vec![1.0f64; b * 2];
    let mut w32 = Workspace::new();
    let mut w64 = Workspace::new();
    let mut g32 = vec![0.0f32; net.num_params()];
    let mut g64 = vec![0.0f64; net.num_params()];
    net.forward(&p32, o32.view(), None, &mut w32).expect("f");
    net.backward(&p32, o32.view(), None, &mut w32, &d32, &mut g32, None)
        .expect("b");
    net.forward(&p64, o64.view(), None, &mut w64).expect("f");
    net.backward(&p64, o64.view(), None, &mut w64, &d64, &mut g64, None)
        .expect("b");
    let g32d: Vec<f64> = g32.iter().map(|&v| v as f64).collect();
    let num: f64 = g32d
        .iter()
        .zip(&g64)
        .map(|(a, b)| (a - b) * (a - b))
        .sum::<f64>()
        .sqrt();
    let den: f64 = g64.iter().map(|b| b * b).sum::<f64>().sqrt();
    // f32 rounding over sums of ~100 terms: 1e-5 relative is ample, a wrong index is O(1).
    assert!(num / den < 1e-5, "rel {}", num / den);
}

#[test]
fn shape_errors_are_reported() {
    let cfg = small_cfg(Arch::Transformer);
    let net = Net::critic(&cfg).expect("net");
    let mut rng = StdRng::seed_from_u64(1);
    let p: Vec<f64> = net.init_params(&mut rng);
    let obs = small_obs(&mut rng, 3, 5);
    let mut ws = Workspace::new();
    assert!(matches!(
        net.forward(&p, obs.view(), None, &mut ws),
        Err(NnError::Shape {
            name: "actions",
            ..
        })
    ));
    assert!(net
        .forward(&p[1..], obs.view(), Some(&[0.0; 12]), &mut ws)
        .is_err());
    let mut g = vec![0.0; p.len()];
    assert!(
        net.backward(
            &p,
            obs.view(),
            Some(&[0.0; 12]),
            &mut ws,
            &[0.0; 6],
            &mut g,
            None
        )
        .is_err(),
        "backward without forward must be refused"
    );
    let other = Obs::<f64>::zeros(2, 3, 7);
    assert!(net
        .forward(&p, other.view(), Some(&[0.0; 12]), &mut ws)
        .is_err());
}

// ---------------------------------------------------------------- Adam

#[test]
fn adam_two_steps_by_hand() {
    // p0 = 1, g1 = 0.5, g2 = -0.25, lr 0.1, betas 0.9/0.999, eps 1e-8.
    // step 1: m = 0.05, v = 0.00025, m_hat = 0.5, v_hat = 0.25 -> p = 1 - 0.1*0.5/(0.5+1e-8)
    // step 2: m = 0.045 - 0.025 = 0.02, v = 0.00024975 + 0.0000625 = 0.00031225,
    //         m_hat = 0.02/0.19, v_hat = 0.00031225/0.001999
    let cfg = AdamConfig {
        lr: 0.1,
        ..AdamConfig::default()
    };
    let mut adam = Adam::<f64>::new(cfg, 1);
    let mut p = [1.0];
    adam.step(&mut p, &mut [0.5]);
    let p1 = 1.0 - 0.1 * 0.5 / (0.5 + 1e-8);
    assert!((p[0] - p1).abs() < 1e-15);
    assert!((p[0] - 0.9).abs() < 1e-8);
    adam.step(&mut p, &mut [-0.25]);
    let p2 = p1 - 0.1 * (0.02 / 0.19) / ((0.00031225f64 / 0.001999).sqrt() + 1e-8);
    assert!((p[0] - p2).abs() < 1e-14, "{} vs {p2}", p[0]);
    assert!((p[0] - 0.873_366).abs() < 1e-6, "{}", p[0]);
}

#[test]
fn adam_weight_decay_and_clipping() {
    // clip: g = (3, 4), norm 5, max 1 -> g * 1/(5 + 1e-6).
    let mut g = [3.0f64, 4.0];
    let n = clip_grad_norm(&mut g, 1.0);
    assert_eq!(n, 5.0);
    assert!((g[0] - 3.0 / (5.0 + 1e-6)).abs() < 1e-15);
    let mut g = [0.3f64, 0.4];
    clip_grad_norm(&mut g, 1.0);
    assert_eq!(g, [0.3, 0.4], "below the threshold nothing changes");
    // Clipping changes step 2 (step 1 of Adam is scale-free): g1 = (3, 4) clipped to norm 1,
    // g2 = (0.3, 0.4) unclipped. Coordinate 0 by hand, weight decay 0.5 (AdamW).
    let cfg = AdamConfig {
        lr: 0.1,
        weight_decay: 0.5,
        clip_norm: Some(1.0),
        ..AdamConfig::default()
    };
    let mut adam = Adam::<f64>::new(cfg, 2);
    let mut p = [1.0, -1.0];
    adam.step(&mut p, &mut [3.0, 4.0]);
    adam.step(&mut p, &mut [0.3, 0.4]);
    let c = 3.0 / (5.0 + 1e-6);
    let m1 = 0.1 * c;
    let v1 = 0.001 * c * c;
    let p1 = 1.0 * (1.0 - 0.05) - 0.1 * (m1 / 0.1) / ((v1 / 0.001f64).sqrt() + 1e-8);
    let m2 = 0.9 * m1 + 0.1 * 0.3;
    let v2 = 0.999 * v1 + 0.001 * 0.09;
    let want = p1 * 0.95 - 0.1 * (m2 / 0.19) / ((v2 / (1.0 - 0.999f64 * 0.999)).sqrt() + 1e-8);
    assert!((p[0] - want).abs() < 1e-14, "{} vs {want}", p[0]);
}

// ---------------------------------------------------------------- checkpoints

fn saved(dir: &std::path::Path) -> (Net, Net, Vec<f32>, Vec<f32>, PathBuf, CheckpointMeta) {
    let mut cfg = NetConfig::paper(Arch::Transformer, 6, 100);
    cfg.log_std = true;
    let a = Net::actor(&cfg).expect("a");
    let c = Net::critic(&cfg).expect("c");
    let mut rng = StdRng::seed_from_u64(12);
    let pa: Vec<f32> = a.init_params(&mut rng);
    let pc: Vec<f32> = c.init_params(&mut rng);
    let meta = CheckpointMeta {
        net: cfg,
        config_hash: config_hash("x = 1"),
        step: 77,
        safety_margin_slots: None,
    };
    let path = dir.join("ck.safetensors");
    save_checkpoint(&path, &[(&a, &pa), (&c, &pc)], &meta).expect("save");
    (a, c, pa, pc, path, meta)
}

#[test]
fn checkpoint_round_trip_bit_exact() {
    let dir = tmp_dir("ckpt");
    let (a, c, pa, pc, path, meta) = saved(&dir);
    let (ps, m2) = load_checkpoint(&path, &[&a, &c]).expect("load");
    let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    assert_eq!(bits(&ps[0]), bits(&pa));
    assert_eq!(bits(&ps[1]), bits(&pc));
    assert_eq!(m2, meta);
    let (net, p, _) = checkpoint::load_actor(&path).expect("actor");
    assert_eq!(net, a);
    assert_eq!(bits(&p), bits(&pa));
    // No temporary file left behind.
    let names: Vec<_> = std::fs::read_dir(&dir).expect("dir").collect();
    assert_eq!(names.len(), 1);
}

#[test]
fn the_same_checkpoint_gives_the_same_bytes() {
    // The metadata travels as a `HashMap`, whose order is seeded per map: without the sorted
    // header, eight saves of one checkpoint in one process differ in their bytes.
    let dir = tmp_dir("ckpt-bytes");
    let (a, c, pa, pc, path, meta) = saved(&dir);
    let first = std::fs::read(&path).expect("read");
    for i in 0..8 {
        let again = dir.join(format!("again{i}.safetensors"));
        save_checkpoint(&again, &[(&a, &pa), (&c, &pc)], &meta).expect("save");
        let bytes = std::fs::read(&again).expect("read");
        assert!(
            bytes == first,
            "save {i}: the bytes differ from the first save's"
        );
    }
    let header = String::from_utf8_lossy(&first[8..200]).to_string();
    assert!(
        header.starts_with("{\"__metadata__\":{\"arch\""),
        "{header}"
    );
    let (ps, m2) = load_checkpoint(&path, &[&a, &c]).expect("load");
    assert_eq!((ps[0].len(), ps[1].len(), m2), (pa.len(), pc.len(), meta));
}

#[test]
fn corrupted_checkpoints_are_rejected() {
    let dir = tmp_dir("corrupt");
    let (a, c, pa, _pc, path, meta) = saved(&dir);
    let bytes = std::fs::read(&path).expect("read");
    let bad = dir.join("bad.safetensors");
    let check = |data: &[u8], what: &str| {
        std::fs::write(&bad, data).expect("write");
        let e = load_checkpoint(&bad, &[&a, &c]).expect_err(what);
        assert!(!e.to_string().is_empty());
        e
    };
    // Truncated anywhere: a format error, never a panic.
    for cut in [0, 4, 8, 100, bytes.len() / 2, bytes.len() - 1] {
        let e = check(&bytes[..cut], "truncated");
        assert!(
            matches!(e, CheckpointError::Format { .. }),
            "cut {cut}: {e}"
        );
    }
    // Garbage header.
    let mut g = bytes.clone();
    g[8] = b'#';
    check(&g, "header");
    // NaN in a tensor.
    let mut t = vec![(
        String::from("actor.fc2.bias"),
        vec![2],
        &[f32::NAN, 0.0][..],
    )];
    write_tensors(&bad, &t, None).expect("w");
    assert!(matches!(
        read_tensors(&bad),
        Err(CheckpointError::NonFinite { .. })
    ));
    // Wrong shape / missing tensor / unexpected tensor, with a valid header.
    let mut tensors: Vec<(String, Vec<usize>, &[f32])> = a
        .table
        .entries
        .iter()
        .map(|e| (e.name.clone(), e.shape.clone(), &pa[e.range()]))
        .collect();
    let meta_map = || {
        let dir2 = tmp_dir("meta");
        let p = dir2.join("m.safetensors");
        save_checkpoint(&p, &[(&a, &pa)], &meta).expect("s");
        read_tensors(&p).expect("r").1
    };
    let mm = meta_map();
    tensors[0].1 = vec![5, 32];
    write_tensors(&bad, &tensors, Some(mm.clone())).expect("w");
    assert!(matches!(
        load_checkpoint(&bad, &[&a]),
        Err(CheckpointError::Shape { .. })
    ));
    tensors[0].1 = a.table.entries[0].shape.clone();
    let last = tensors.pop().expect("non-empty");
    write_tensors(&bad, &tensors, Some(mm.clone())).expect("w");
    assert!(matches!(
        load_checkpoint(&bad, &[&a]),
        Err(CheckpointError::Missing { .. })
    ));
    tensors.push(last);
    t = vec![(String::from("actor.extra"), vec![1], &[0.0][..])];
    tensors.extend(t);
    write_tensors(&bad, &tensors, Some(mm)).expect("w");
    assert!(matches!(
        load_checkpoint(&bad, &[&a]),
        Err(CheckpointError::Unexpected { .. })
    ));
    // No metadata.
    tensors.pop();
    write_tensors(&bad, &tensors, None).expect("w");
    assert!(matches!(
        load_checkpoint(&bad, &[&a]),
        Err(CheckpointError::Meta { .. })
    ));
    // Missing file.
    assert!(matches!(
        load_checkpoint(&dir.join("nope"), &[&a]),
        Err(CheckpointError::Read { .. })
    ));
}

#[test]
fn dump_writes_consistent_files() {
    let dir = tmp_dir("dump");
    dump::dump(&dir, Arch::Transformer, 12, 3, 6, 100).expect("dump");
    let (model, meta) = read_tensors(&dir.join("model.safetensors")).expect("model");
    assert_eq!(meta.get("arch").map(String::as_str), Some("transformer"));
    let (batch, _) = read_tensors(&dir.join("batch.safetensors")).expect("batch");
    let (out, _) = read_tensors(&dir.join("outputs.safetensors")).expect("out");
    assert_eq!(batch["poi_feat"].0, vec![2, 100, 4]);
    assert_eq!(out["actor_out"].0, vec![12, 2]);
    assert_eq!(out["critic_q"].0, vec![12, 1]);
    for (name, (shape, _)) in &model {
        assert_eq!(&out[&format!("grad.{name}")].0, shape, "{name}");
    }
    assert_eq!(out.len(), model.len() + 2);
    // The agent with nothing in view: its attention contributes nothing, so the gradient of
    // the uav attention output bias only comes from the other agents -- check instead that the
    // dumped actor output matches a recomputation from the dumped files.
    let cfg = NetConfig::paper(Arch::Transformer, 6, 100);
    let a = Net::actor(&cfg).expect("a");
    let (ps, _) = load_checkpoint(&dir.join("model.safetensors"), &[&a]).expect("load");
    let obs = Obs::<f32> {
        envs: 2,
        n: 6,
        m: 5,
        k: 100,
        nbr_dim: UAV_FEAT,
        self_feat: batch["self_feat"].1.clone(),
        nbr_feat: batch["nbr_feat"].1.clone(),
        nbr_mask: batch["nbr_mask"].1.clone(),
        poi_feat: batch["poi_feat"].1.clone(),
        poi_mask: batch["poi_mask"].1.clone(),
    };
    assert!(obs.nbr_mask[..5].iter().all(|&v| v == 0.0));
    let mut ws = Workspace::new();
    let y = a.forward(&ps[0], obs.view(), None, &mut ws).expect("f");
    assert_eq!(y, &out["actor_out"].1[..]);
    assert!(
        dump::dump(&dir, Arch::Mlp, 7, 3, 6, 100).is_err(),
        "7 agents is not 6k"
    );
    dump::dump(&dir, Arch::Mlp, 6, 3, 6, 100).expect("mlp dump");
}

#[test]
fn bench_lines_have_the_design_keys() {
    let lines = bench::bench_nn_cpu(Arch::Transformer, 2, 6, 100, 0.0).expect("bench");
    assert_eq!(lines.len(), 3);
    for (l, pass) in lines
        .iter()
        .zip(["actor_fwd", "actor_fwd_bwd", "critic_fwd_bwd"])
    {
        let v: serde_json::Value = serde_json::from_str(l).expect("json");
        assert_eq!(v["bench"], "nn");
        assert_eq!(v["backend"], "cpu");
        assert_eq!(v["pass"], pass);
        assert_eq!(v["agents"], 12);
        assert_eq!(v["uav_nbrs"], 5);
        assert_eq!(v["pois"], 100);
        assert!(v["agents_per_s"].as_f64().expect("num") > 0.0);
        assert!(v["gflops"].as_f64().expect("num") > 0.0);
    }
}

#[test]
fn flop_count_by_hand() {
    // Paper actor, standard formulation, 2 FLOPs per multiply-add:
    // q + self 2*2*5*32 = 640; uav: kv 2*2*5*5*32 = 3200, scores+sum 2*2*5*32 = 640,
    // W_o 2*32*32 = 2048; poi: kv 2*2*100*4*32/6 = 8533.3, scores+sum 2*2*100*32 = 12800,
    // W_o 2048; head 2*96*32 + 2*32*2 = 6272.
    let net = Net::actor(&NetConfig::paper(Arch::Transformer, 6, 100)).expect("net");
    let f = bench::forward_flops(&net);
    let want = 640.0 + 3200.0 + 640.0 + 2048.0 + 51200.0 / 6.0 + 12800.0 + 2048.0 + 6272.0;
    assert!((f.nominal - want).abs() < 1e-6, "{} vs {want}", f.nominal);
}

#[test]
fn parameter_counts_by_hand() {
    // docs/MODEL.md: enc 2*(32*5+32) + 2*(32*5+32) + (32*32+32) + 2*(32*4+32) + (32*32+32) = 3200;
    // actor head 32*96+32 + 2*32+2 = 3170; critic head 32*98+32 + 32+1 = 3201;
    // mlp enc 32*430+32 = 13792, actor head 32*32+32 + 66, critic head 32*34+32 + 33.
    let t = NetConfig::paper(Arch::Transformer, 6, 100);
    let m = NetConfig::paper(Arch::Mlp, 6, 100);
    let count = |c: &NetConfig, k| Net::new(c, k, "p").expect("net").num_params();
    assert_eq!(count(&t, NetKind::Actor), 6370);
    assert_eq!(count(&t, NetKind::Critic), 6401);
    assert_eq!(count(&m, NetKind::Actor), 14914);
    assert_eq!(count(&m, NetKind::Critic), 14945);
    let mut ls = t.clone();
    ls.log_std = true;
    assert_eq!(count(&ls, NetKind::Actor), 6372);
}
