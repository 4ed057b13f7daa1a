//! `shaders/nn_adam.wgsl` against its CPU twin `nn::Adam::step` (with `clip_grad_norm`): three
//! consecutive steps from the same state, at sizes below, at and far above the norm kernel's 64
//! threads and not multiples of the workgroup, with the clip active, inactive and off, and with
//! weight decay; parameters, both moments and the clipped gradient compared after every step.

mod common;
use acp_gpu::gpu::buffers::{read_into, Transfers};
use acp_gpu::gpu::nn_adam::AdamGpu;
use acp_gpu::nn::{Adam, AdamConfig};
use rand::{Rng, SeedableRng};

#[test]
fn adam_steps_match_the_cpu() {
    let Some(ctx) = common::gpu("adam_steps_match_the_cpu") else {
        return;
    };
    let mut rng = rand::rngs::StdRng::seed_from_u64(9);
    for n in [1usize, 63, 64, 65, 6_151, 70_001] {
        // The gradient's norm is about sqrt(n) / 2: clip 0.1 is active, 1e6 is not.
        for (clip, wd) in [(Some(0.1), 0.0), (Some(1e6), 0.0), (None, 0.01)] {
            let cfg = AdamConfig {
                lr: 3e-4,
                clip_norm: clip,
                weight_decay: wd,
                ..AdamConfig::default()
            };
            let mut cpu = Adam::<f32>::new(cfg, n);
            let mut p: Vec<f32> = (0..n).map(|_| rng.random_range(-1.0..1.0)).collect();
            let dev = AdamGpu::new(&ctx, n).unwrap();
            for step in 0..3 {
                let g: Vec<f32> = (0..n).map(|_| rng.random_range(-1.0..1.0)).collect();
                let mut t = Transfers::default();
                dev.upload_state(&ctx, &cpu, &p, &mut t).unwrap();
                dev.upload_grads(&ctx, &g, &mut t);
                let mut enc = ctx.device.create_command_encoder(&Default::default());
                dev.record(&ctx, &mut enc).unwrap();
                ctx.queue.submit([enc.finish()]);
                let (mut pd, mut md, mut vd, mut gd, mut nd) = (
                    vec![0f32; n],
                    vec![0f32; n],
                    vec![0f32; n],
                    vec![0f32; n],
                    [0f32],
                );
                read_into(&ctx, &dev.p, 0, &mut pd).unwrap();
                read_into(&ctx, &dev.m, 0, &mut md).unwrap();
                read_into(&ctx, &dev.v, 0, &mut vd).unwrap();
                read_into(&ctx, &dev.g, 0, &mut gd).unwrap();
                read_into(&ctx, &dev.norm, 0, &mut nd).unwrap();
                let (p0, m0) = (p.clone(), cpu.m.clone());
                let mut gc = g.clone();
                let norm = cpu.step(&mut p, &mut gc);
                let what = format!("n {n} clip {clip:?} wd {wd} step {step}");
                if clip.is_some() {
                    // f32 tree sum against the twin's f64 index-order sum: 1e-5 relative.
                    assert!(
                        ((nd[0] as f64 - norm) / norm).abs() < 1e-5,
                        "{what}: norm {} vs {norm}",
                        nd[0]
                    );
                }
                for i in 0..n {
                    // The clip factor differs by the norm's rounding (1e-5 relative above), the
                    // moments by the ULPs of one multiply-add each (m's two terms may cancel:
                    // relative to their sizes); the step by the same plus the `sqrt` ULPs: 1e-3
                    // of the step's own size (lr) on p. An indexing or bias-correction error is
                    // O(1) of the step.
                    let m_scale = 0.9 * m0[i].abs() + 0.1 * gc[i].abs();
                    let ok = common::close(gd[i], gc[i], 2e-5, 1e-12)
                        && (md[i] - cpu.m[i]).abs() <= 2e-5 * m_scale + 1e-12
                        && common::close(vd[i], cpu.v[i], 5e-5, 1e-15)
                        && (pd[i] - p[i]).abs() <= 1e-3 * (p0[i] - p[i]).abs().max(1e-7) + 1e-7;
                    assert!(
                        ok,
                        "{what} [{i}]: g {} / {}, m {} / {}, v {} / {}, p {} / {} (from {})",
                        gd[i], gc[i], md[i], cpu.m[i], vd[i], cpu.v[i], pd[i], p[i], p0[i]
                    );
                }
            }
        }
    }
}
