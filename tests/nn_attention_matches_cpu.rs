//! `shaders/nn_attention.wgsl` against its CPU twins `nn::attention::{attn_fwd,
//! attn_bwd_agent, attn_bwd_weight}` on seeded random inputs: single entity, all-masked rows,
//! neighbours (per agent, 5 features) and PoIs (per env, 4 features), batch sizes that are not
//! multiples of the workgroup size (1, 7, 66, 303) and the paper batch (3072 x 100 PoIs). The
//! twins are in turn tied to the per-agent `Attention` of the FD-checked networks.

mod common;
use acp_gpu::gpu::nn_attention::AttentionGpu;
use acp_gpu::nn::attention::{
    attn_bwd_agent, attn_bwd_weight, attn_fwd, transpose_entities, Attention, AttnCache, AttnDims,
};
use acp_gpu::nn::linear::Linear;
use common::gpu;
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

fn rel(a: &[f32], b: &[f32]) -> f64 {
    let num: f64 = a.iter().zip(b).map(|(x, y)| ((x - y) as f64).powi(2)).sum();
    let den: f64 = b.iter().map(|y| (*y as f64).powi(2)).sum();
    if den == 0.0 {
        return if num == 0.0 { 0.0 } else { f64::INFINITY };
    }
    (num / den).sqrt()
}

struct Case {
    a: AttnDims,
    ent: Vec<f32>,
    mask: Vec<f32>,
    q: Vec<f32>,
    wp: Vec<f32>,
    datt: Vec<f32>,
}

fn case(
    rng: &mut StdRng,
    b: usize,
    n_uav: usize,
    n: usize,
    de: usize,
    shared: bool,
    p: f64,
) -> Case {
    let a = AttnDims {
        b,
        n_uav,
        n,
        de,
        d: 32,
        heads: 2,
        dh: 16,
        shared,
    };
    let ents = if shared { b / n_uav } else { b };
    let mut r = |len: usize, lo: f32, hi: f32| -> Vec<f32> {
        (0..len).map(|_| rng.random_range(lo..hi)).collect()
    };
    let ent = r(ents * n * de, -2.0, 2.0);
    let q = r(b * 32, -1.0, 1.0);
    let wp = r(a.param_len(), -0.5, 0.5);
    let datt = r(b * 32, -1.0, 1.0);
    let mut mask: Vec<f32> = r(b * n, 0.0, 1.0)
        .into_iter()
        .map(|u| if (u as f64) < p { 1.0 } else { 0.0 })
        .collect();
    if b > 2 {
        mask[2 * n..3 * n].fill(0.0); // agent 2 sees nothing
    }
    Case {
        a,
        ent,
        mask,
        q,
        wp,
        datt,
    }
}

fn cases(rng: &mut StdRng) -> Vec<Case> {
    vec![
        case(rng, 1, 1, 1, 5, false, 1.0),
        case(rng, 7, 1, 5, 5, false, 0.5),
        case(rng, 303, 1, 5, 5, false, 0.0),
        // Neighbour tokens with the neighbours' actions (`train.critic_nbr_actions`).
        case(rng, 1, 1, 1, 7, false, 1.0),
        case(rng, 66, 1, 5, 7, false, 0.6),
        case(rng, 66, 6, 100, 4, true, 0.6),
        case(rng, 3072, 6, 100, 4, true, 0.7),
    ]
}

#[test]
fn nn_attention_matches_cpu() {
    let Some(ctx) = gpu("nn_attention_matches_cpu") else {
        return;
    };
    let mut rng = StdRng::seed_from_u64(23);
    for c in cases(&mut rng) {
        let a = c.a;
        let mut g = AttentionGpu::new(&ctx, a).expect("attention");
        g.upload(&ctx, &c.ent, &c.mask, &c.q, &c.wp, &c.datt);
        g.forward(&ctx).expect("fwd");
        g.backward(&ctx).expect("bwd");
        let mut att = vec![0.0; a.b * a.d];
        let mut cache = vec![0.0; a.b * a.cache_stride()];
        let mut dq = vec![0.0; a.b * a.d];
        let mut tmp = vec![0.0; a.b * a.tmp_stride()];
        let mut dw = vec![0.0; a.param_len()];
        AttentionGpu::read(&ctx, &g.att, &mut att).expect("att");
        AttentionGpu::read(&ctx, &g.cache, &mut cache).expect("cache");
        AttentionGpu::read(&ctx, &g.dq, &mut dq).expect("dq");
        AttentionGpu::read(&ctx, &g.tmp, &mut tmp).expect("tmp");
        AttentionGpu::read(&ctx, &g.dw, &mut dw).expect("dw");

        let mut catt = vec![0.0; a.b * a.d];
        let mut ccache = vec![0.0; a.b * a.cache_stride()];
        attn_fwd(&a, &c.ent, &c.mask, &c.q, &c.wp, &mut catt, &mut ccache);
        // f32, same loop order; the device may fuse multiply-adds and its exp differs by a few
        // ULP: 1e-5 relative.
        let tol = 1e-5;
        let what = format!("b={} n={} de={}", a.b, a.n, a.de);
        let e = rel(&att, &catt);
        assert!(e < tol, "att {what}: {e}");
        let e = rel(&cache, &ccache);
        assert!(e < tol, "cache {what}: {e}");
        if c.mask.iter().all(|&m| m == 0.0) {
            assert!(att.iter().all(|&v| v == 0.0), "nothing valid: zero output");
        }
        // Backward kernels fed the device's own cache, so each kernel is checked on its own.
        let mut cdq = vec![0.0; a.b * a.d];
        let mut ctmp = vec![0.0; a.b * a.tmp_stride()];
        attn_bwd_agent(
            &a, &c.ent, &c.mask, &c.wp, &c.datt, &cache, &mut cdq, &mut ctmp,
        );
        let e = rel(&dq, &cdq);
        assert!(e < tol, "dq {what}: {e}");
        let e = rel(&tmp, &ctmp);
        assert!(e < tol, "tmp {what}: {e}");
        let mut cdw = vec![0.0; a.param_len()];
        attn_bwd_weight(&a, &c.q, &c.datt, &cache, &tmp, &mut cdw);
        let e = rel(&dw, &cdw);
        assert!(e < tol, "dw {what}: {e}");
    }
}

/// Transposes the `[rows, cols]` block at `at` of `src` into `dst`.
fn transpose(src: &[f32], dst: &mut [f32], at: usize, rows: usize, cols: usize) {
    for r in 0..rows {
        for c in 0..cols {
            dst[at + c * rows + r] = src[at + r * cols + c];
        }
    }
}

#[test]
fn attention_twins_match_the_training_path() {
    let mut rng = StdRng::seed_from_u64(29);
    for c in cases(&mut rng).into_iter().take(4) {
        let a = c.a;
        let (d, de) = (a.d, a.de);
        let lin = |w: usize, inp: usize| Linear {
            w,
            b: w + d * inp,
            inp,
            out: d,
        };
        let att_l = Attention {
            k: lin(0, de),
            v: lin(d * de + d, de),
            o: lin(2 * d * de + 2 * d, d),
            d_e: de,
            heads: a.heads,
            dh: a.dh,
        };
        assert_eq!(att_l.block(), 0..a.param_len());
        let p = &c.wp;
        let mut pt = p.clone();
        transpose(p, &mut pt, att_l.k.w, d, de);
        transpose(p, &mut pt, att_l.v.w, d, de);
        transpose(p, &mut pt, att_l.o.w, d, d);

        let mut catt = vec![0.0; a.b * d];
        let mut cache = vec![0.0; a.b * a.cache_stride()];
        attn_fwd(&a, &c.ent, &c.mask, &c.q, p, &mut catt, &mut cache);
        let mut cdq = vec![0.0; a.b * d];
        let mut tmp = vec![0.0; a.b * a.tmp_stride()];
        attn_bwd_agent(&a, &c.ent, &c.mask, p, &c.datt, &cache, &mut cdq, &mut tmp);
        let mut cdw = vec![0.0; a.param_len()];
        attn_bwd_weight(&a, &c.q, &c.datt, &cache, &tmp, &mut cdw);

        let mut gt = vec![0.0f32; a.param_len()];
        let mut scratch = vec![0.0f32; a.n];
        let mut ent_t = vec![0.0f32; a.n * de];
        // W_o is applied by the caller for a batch of agents (here one at a time, by hand).
        let wo = |r: usize, cc: usize| p[att_l.o.w + r * d + cc];
        for b in 0..a.b {
            let eb = if a.shared {
                (b / a.n_uav) * a.n * de
            } else {
                b * a.n * de
            };
            let ent = &c.ent[eb..eb + a.n * de];
            transpose_entities(ent, a.n, de, &mut ent_t);
            let mask = &c.mask[b * a.n..(b + 1) * a.n];
            let q = &c.q[b * d..(b + 1) * d];
            let (mut ebar, mut o, mut alpha) = (
                vec![0.0; a.heads * de],
                vec![0.0; d],
                vec![0.0; a.heads * a.n],
            );
            let cache_l = AttnCache {
                ebar: &mut ebar,
                o: &mut o,
                alpha: &mut alpha,
            };
            let valid = att_l.forward(p, &pt, q, &ent_t, mask, cache_l);
            let att: Vec<f32> = (0..d)
                .map(|r| {
                    if valid {
                        p[att_l.o.b + r] + (0..d).map(|cc| wo(r, cc) * o[cc]).sum::<f32>()
                    } else {
                        0.0
                    }
                })
                .collect();
            let e = rel(&att, &catt[b * d..(b + 1) * d]);
            assert!(e < 1e-5, "att agent {b}: {e}");
            let mut dq = vec![0.0; d];
            let datt = &c.datt[b * d..(b + 1) * d];
            let mut dout = vec![0.0f32; d];
            if valid {
                for r in 0..d {
                    gt[att_l.o.b + r] += datt[r];
                    for cc in 0..d {
                        // Transposed layout: W_o's (r, cc) at cc * rows + r.
                        gt[att_l.o.w + cc * d + r] += datt[r] * o[cc];
                        dout[cc] += wo(r, cc) * datt[r];
                    }
                }
            }
            att_l.backward(
                p,
                &pt,
                q,
                &ent_t,
                mask,
                &dout,
                (&ebar, &alpha),
                &mut gt,
                &mut dq,
                &mut scratch,
            );
            let e = rel(&dq, &cdq[b * d..(b + 1) * d]);
            assert!(e < 1e-5, "dq agent {b}: {e}");
        }
        // gt is in the transposed layout: bring the weight blocks back to [out, in].
        let mut g = gt.clone();
        for (at, rows, cols) in [(att_l.k.w, d, de), (att_l.v.w, d, de), (att_l.o.w, d, d)] {
            for r in 0..rows {
                for cc in 0..cols {
                    g[at + r * cols + cc] = gt[at + cc * rows + r];
                }
            }
        }
        let e = rel(&g, &cdw);
        assert!(e < 1e-5, "dw b={}: {e}", a.b);
        assert!(cdw.iter().any(|&v| v != 0.0) || c.mask.iter().all(|&m| m == 0.0));
    }
}
