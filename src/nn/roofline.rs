//! `acp-gpu bench gemm`: the machine's FMA peak and the matrix products of the model's own
//! shapes measured in the same run, and their ratio (the roofline line of docs/PERF.md).
//!
//! The peak is an FMA-bound loop (12 independent accumulator registers, enough to cover the
//! FMA latency on two pipes) on every rayon thread at once, at the widest vector width the CPU
//! has (AVX-512, else AVX2 + FMA; other CPUs report no peak). The products are those of the
//! batched layers (`model.rs`): a batch of 12 288 agents (a PPO minibatch at 512 envs) cut into
//! chunks of [`CHUNK`] rows, chunks spread over the threads, each product through
//! [`super::gemm::gemm`] as the model calls it; and the single `[3072 x 98] x [98 x 32]`
//! product on one thread against one thread's peak.

use super::gemm::{gemm, Mat, MatMut};
use super::model::CHUNK;
use rayon::prelude::*;
use std::time::Instant;

/// One roofline measurement, printed as a JSON line.
#[derive(Debug, Clone, serde::Serialize)]
pub struct RooflineLine {
    pub bench: &'static str,
    /// `fma_peak`, or the layer and pass of a product.
    pub kernel: String,
    pub threads: usize,
    /// Product sizes `C[m x n] += A[m x k] B[k x n]` per call (0 for the peak).
    pub m: usize,
    pub k: usize,
    pub n: usize,
    pub calls: usize,
    pub gflops: f64,
    /// `gflops` over the FMA peak on the same number of threads.
    pub of_peak: Option<f64>,
}

/// FLOPs per call of the peak loop's body: 12 registers x lanes x 2.
#[cfg(target_arch = "x86_64")]
mod peak {
    use std::arch::x86_64::*;

    #[target_feature(enable = "avx512f")]
    pub fn fma512(iters: u64, x: f32) -> f32 {
        let (a, b) = (_mm512_set1_ps(x), _mm512_set1_ps(1e-7));
        let mut acc = [_mm512_set1_ps(1.0); 12];
        for _ in 0..iters {
            for v in acc.iter_mut() {
                *v = _mm512_fmadd_ps(*v, a, b);
            }
        }
        acc.iter().map(|&v| _mm512_reduce_add_ps(v)).sum()
    }

    #[target_feature(enable = "avx2,fma")]
    pub fn fma256(iters: u64, x: f32) -> f32 {
        let (a, b) = (_mm256_set1_ps(x), _mm256_set1_ps(1e-7));
        let mut acc = [_mm256_set1_ps(1.0); 12];
        for _ in 0..iters {
            for v in acc.iter_mut() {
                *v = _mm256_fmadd_ps(*v, a, b);
            }
        }
        let mut s = 0.0;
        for v in acc {
            let mut l = [0f32; 8];
            // SAFETY: `l` holds 8 floats.
            unsafe { _mm256_storeu_ps(l.as_mut_ptr(), v) };
            s += l.iter().sum::<f32>();
        }
        s
    }
}

/// FLOP/s of the FMA loop on `threads` threads at once (`None`: no AVX2 + FMA).
fn fma_peak(threads: usize, min_secs: f64) -> Option<f64> {
    #[cfg(target_arch = "x86_64")]
    {
        let wide = std::arch::is_x86_feature_detected!("avx512f");
        let fma = std::arch::is_x86_feature_detected!("avx2")
            && std::arch::is_x86_feature_detected!("fma");
        if !(wide || fma) {
            return None;
        }
        let lanes = if wide { 16 } else { 8 };
        let run = |iters: u64| -> f64 {
            let t = Instant::now();
            let s: f32 = (0..threads)
                .into_par_iter()
                .map(|i| {
                    let x = 0.999_999 - i as f32 * 1e-9;
                    // SAFETY: the features were detected above.
                    unsafe {
                        if wide {
                            peak::fma512(iters, x)
                        } else {
                            peak::fma256(iters, x)
                        }
                    }
                })
                .sum();
            std::hint::black_box(s);
            t.elapsed().as_secs_f64()
        };
        let mut iters = 1u64 << 16;
        while run(iters) < min_secs / 4.0 {
            iters *= 2;
        }
        let secs = (0..3).map(|_| run(iters)).fold(f64::INFINITY, f64::min);
        Some((threads as u64 * iters * 12 * lanes * 2) as f64 / secs)
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        let _ = (threads, min_secs);
        None
    }
}

/// Best-of-3 seconds of `f` after a warm-up, each timing at least `min_secs / 4`.
fn best_secs(min_secs: f64, mut f: impl FnMut()) -> f64 {
    f();
    let mut reps = 1;
    loop {
        let t = Instant::now();
        for _ in 0..reps {
            f();
        }
        if t.elapsed().as_secs_f64() >= min_secs / 4.0 {
            break;
        }
        reps *= 2;
    }
    (0..3)
        .map(|_| {
            let t = Instant::now();
            for _ in 0..reps {
                f();
            }
            t.elapsed().as_secs_f64() / reps as f64
        })
        .fold(f64::INFINITY, f64::min)
}

/// The peak and the model's products, one JSON line each.
pub fn bench_roofline(min_secs: f64) -> Vec<String> {
    let threads = rayon::current_num_threads();
    let peak = fma_peak(threads, min_secs);
    let peak1 = if threads == 1 {
        peak
    } else {
        rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build()
            .ok()
            .and_then(|p| p.install(|| fma_peak(1, min_secs)))
    };
    let mut lines = vec![RooflineLine {
        bench: "roofline",
        kernel: "fma_peak".into(),
        threads,
        m: 0,
        k: 0,
        n: 0,
        calls: 0,
        gflops: peak.unwrap_or(f64::NAN) * 1e-9,
        of_peak: peak.map(|_| 1.0),
    }];
    const AGENTS: usize = 12_288;
    let chunks = AGENTS / CHUNK;
    // (kernel, m, k, n): per chunk of CHUNK agents, as `Net::chunk_forward` / `chunk_backward`
    // call them on the paper's actor (D = 32, z = 96, hidden 32).
    let shapes = [
        ("fc1_forward", CHUNK, 96, 32),
        ("fc1_weight_grad", 96, CHUNK, 32),
        ("fc1_input_grad", CHUNK, 32, 96),
        ("attn_o_forward", CHUNK, 32, 32),
        ("attn_o_weight_grad", 32, CHUNK, 32),
    ];
    for (kernel, m, k, n) in shapes {
        let a: Vec<f32> = (0..chunks * m * k).map(|i| (i % 7) as f32 * 0.1).collect();
        let b: Vec<f32> = (0..k * n).map(|i| (i % 5) as f32 * 0.1).collect();
        let mut c = vec![0f32; chunks * m * n];
        let secs = best_secs(min_secs, || {
            c.par_chunks_mut(m * n)
                .zip(a.par_chunks(m * k))
                .for_each(|(c, a)| {
                    gemm(
                        Mat::rows(a, m, k, k),
                        Mat::rows(&b, k, n, n),
                        1.0,
                        MatMut::rows(c, m, n, n),
                    )
                });
        });
        let g = (2 * chunks * m * k * n) as f64 / secs;
        lines.push(RooflineLine {
            bench: "roofline",
            kernel: kernel.into(),
            threads,
            m,
            k,
            n,
            calls: chunks,
            gflops: g * 1e-9,
            of_peak: peak.map(|p| g / p),
        });
    }
    // The yardstick: the critic's fc1 over a 3072-agent batch in one product, 1 thread.
    let (m, k, n) = (3072, 98, 32);
    let a: Vec<f32> = (0..m * k).map(|i| (i % 7) as f32 * 0.1).collect();
    let b: Vec<f32> = (0..k * n).map(|i| (i % 5) as f32 * 0.1).collect();
    let mut c = vec![0f32; m * n];
    let secs = best_secs(min_secs, || {
        gemm(
            Mat::rows(&a, m, k, k),
            Mat::rows(&b, k, n, n),
            0.0,
            MatMut::rows(&mut c, m, n, n),
        )
    });
    let g = (2 * m * k * n) as f64 / secs;
    lines.push(RooflineLine {
        bench: "roofline",
        kernel: "critic_fc1_batch_1thread".into(),
        threads: 1,
        m,
        k,
        n,
        calls: 1,
        gflops: g * 1e-9,
        of_peak: peak1.map(|p| g / p),
    });
    lines
        .iter()
        .map(|l| serde_json::to_string(l).unwrap_or_default())
        .collect()
}
