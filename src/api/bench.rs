//! The `bench` job: throughput of the environments (`env`), the network (`nn`) or whole training
//! iterations (`train`) on either backend.

use super::{check_envs, resolve_backend, ApiError, Backend};
use crate::bench::{EnvBench, TrainBench};
use crate::config::Config;
use crate::gpu::GpuEnvBench;
use crate::train::{Algo, TrainBackend};

/// What `acp-gpu bench` takes.
pub struct BenchOptions {
    pub cfg: Config,
    pub backend: Backend,
    /// `env | nn | train | gemm`.
    pub what: String,
    pub envs: usize,
    /// Slots to time (`train`: `steps / train.rollout_slots` iterations).
    pub steps: usize,
    /// `bench train`: `ddpg | td3 | sac | trpo | ppo`.
    pub algo: String,
}

/// One measurement (`Nn`: one JSON line per pass, or per product of `gemm`).
pub enum BenchReport {
    EnvGpu(GpuEnvBench),
    EnvCpu(EnvBench),
    Nn(Vec<String>),
    Train(TrainBench),
}

/// Runs the benchmark `o.what`.
pub fn bench(o: &BenchOptions) -> Result<BenchReport, ApiError> {
    let (config, envs, steps) = (&o.cfg, o.envs, o.steps);
    let algo = Algo::parse(&o.algo).ok_or_else(|| ApiError::Algo(o.algo.clone()))?;
    let (_, ctx) = resolve_backend(o.backend)?;
    if envs == 0 || steps == 0 {
        return Err(ApiError::BenchSizes);
    }
    check_envs("--envs", envs)?;
    let job = match o.what.as_str() {
        "train" => crate::budget::Job::Train {
            envs,
            on_policy: algo.on_policy(),
            pretrain: false,
        },
        _ => crate::budget::Job::Envs { envs },
    };
    super::check_budget(config, job)?;
    let (n, k) = (config.env.num_uavs as usize, config.env.num_pois as usize);
    Ok(match (o.what.as_str(), ctx) {
        ("env", Some(c)) => BenchReport::EnvGpu(
            crate::gpu::bench_env_gpu(&c, config, envs, steps, 16).map_err(ApiError::Device)?,
        ),
        ("env", None) => BenchReport::EnvCpu(crate::bench::bench_env_cpu(config, envs, steps)),
        ("nn", Some(c)) => BenchReport::Nn(
            crate::gpu::nn_net::bench_nn_gpu(&c, envs, n, k, 1.0).map_err(ApiError::Device)?,
        ),
        ("nn", None) => BenchReport::Nn(crate::nn::bench::bench_nn_cpu(
            crate::nn::Arch::Transformer,
            envs,
            n,
            k,
            1.0,
        )?),
        ("gemm", _) => BenchReport::Nn(crate::nn::roofline::bench_roofline(1.0)),
        ("train", ctx) => {
            let backend = match ctx {
                Some(c) => TrainBackend::Gpu(Box::new(c)),
                None => TrainBackend::Cpu,
            };
            let iters = (steps as u32 / config.train.rollout_slots).max(1);
            BenchReport::Train(crate::bench::bench_train(
                config, envs, iters, algo, &backend,
            )?)
        }
        (other, _) => return Err(ApiError::BenchWhat(other.to_string())),
    })
}
