//! The `acp-gpu` command line. CLI only: parsing, dispatch and printing; the work lives in the
//! library. Every error is one line on stderr and exit code 2.

use acp_gpu::config::Config;
use acp_gpu::gpu::{AdapterPref, GpuContext};
use acp_gpu::{bench, eval, policy, report};
use anyhow::{bail, Context, Result};
use clap::{Parser, Subcommand, ValueEnum};
use std::path::PathBuf;

#[derive(Parser)]
#[command(
    name = "acp-gpu",
    version,
    about = "Multi-UAV area coverage: batched environments, baselines and T-MARL training"
)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
enum Backend {
    Cpu,
    Gpu,
    Auto,
}

#[derive(clap::Args)]
struct ConfigArgs {
    /// TOML config file (defaults: the paper's, as in configs/paper.toml).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Override a config key, e.g. `--set env.num_uavs=8` (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    sets: Vec<String>,
    /// cpu | gpu | auto (env ACP_BACKEND; auto = a hardware GPU if present, else cpu).
    #[arg(long, value_enum, env = "ACP_BACKEND", default_value = "auto")]
    backend: Backend,
}

#[derive(Subcommand)]
enum Cmd {
    /// Platform, adapters and the backend `auto` would choose.
    Info,
    /// Evaluate a policy for some episodes; writes OUT/metrics.json and OUT/trajectory.jsonl.
    Eval {
        #[command(flatten)]
        cfg: ConfigArgs,
        /// random | acs-first | f-first | astar
        #[arg(long)]
        policy: String,
        #[arg(long, default_value_t = 4)]
        episodes: usize,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        #[arg(long)]
        out: PathBuf,
        /// Skip trajectory.jsonl (large for many episodes).
        #[arg(long)]
        no_trajectory: bool,
    },
    /// Network utilities (`nn dump`).
    Nn {
        #[command(subcommand)]
        cmd: NnCmd,
    },
    /// Throughput benchmarks (one JSON line per measurement with --json).
    Bench {
        /// env | nn
        what: String,
        #[command(flatten)]
        cfg: ConfigArgs,
        #[arg(long, default_value_t = 512)]
        envs: usize,
        /// Slots to time.
        #[arg(long, default_value_t = 256)]
        steps: usize,
        #[arg(long)]
        json: bool,
    },
}

#[derive(Subcommand)]
enum NnCmd {
    /// Write OUT/model.safetensors (random init), OUT/batch.safetensors (observations, masks,
    /// actions) and OUT/outputs.safetensors (actor_out, critic_q, grad.* of
    /// L = 0.5 sum(actor_out^2) + sum(critic_q)) to check a port to another framework.
    Dump {
        #[command(flatten)]
        cfg: ConfigArgs,
        #[arg(long)]
        out: PathBuf,
        /// transformer | mlp
        #[arg(long, default_value = "transformer")]
        arch: String,
        /// Agents (a multiple of env.num_uavs).
        #[arg(long, default_value_t = 12)]
        batch: usize,
        #[arg(long, default_value_t = 0)]
        seed: u64,
    },
}

fn main() {
    let cli = match Cli::try_parse() {
        Ok(c) => c,
        Err(e) => {
            // Help and version are not errors.
            let code = if e.use_stderr() { 2 } else { 0 };
            let _ = e.print();
            std::process::exit(code);
        }
    };
    if let Err(e) = run(cli) {
        eprintln!("error: {}", format!("{e:#}").replace('\n', " "));
        std::process::exit(2);
    }
}

fn load(c: &ConfigArgs) -> Result<Config> {
    Ok(Config::load(c.config.as_deref(), &c.sets)?)
}

/// The backend that will run (with its device for `gpu`), or why the requested one cannot:
/// `auto` takes a hardware adapter only, else the CPU; `gpu` also takes a software one.
fn resolve_backend(b: Backend) -> Result<(&'static str, Option<GpuContext>)> {
    match b {
        Backend::Cpu => Ok(("cpu", None)),
        Backend::Auto => Ok(match GpuContext::new(AdapterPref::HardwareOnly) {
            Ok(c) => ("gpu", Some(c)),
            Err(_) => ("cpu", None),
        }),
        Backend::Gpu => Ok((
            "gpu",
            Some(GpuContext::new(AdapterPref::AllowSoftware).context("--backend gpu")?),
        )),
    }
}

fn run(cli: Cli) -> Result<()> {
    match cli.cmd {
        Cmd::Info => {
            println!("acp-gpu {}", env!("CARGO_PKG_VERSION"));
            println!(
                "platform: {} {} ({} CPU threads for rayon)",
                std::env::consts::OS,
                std::env::consts::ARCH,
                rayon::current_num_threads()
            );
            println!("backends: cpu (exact reference path), gpu (wgpu)");
            let adapters = acp_gpu::gpu::list_adapters();
            if adapters.is_empty() {
                println!("adapters: none found by wgpu");
            }
            for a in &adapters {
                println!(
                    "adapter: {} | {} | {} | {}{} | max_storage_buffer_binding_size {} | \
                     max_buffer_size {} | max_storage_buffers_per_shader_stage {} | \
                     max_compute_workgroups_per_dimension {} | \
                     max_compute_invocations_per_workgroup {}",
                    a.name,
                    a.device_type,
                    a.backend,
                    a.driver,
                    if a.matches_name_filter {
                        ""
                    } else {
                        " | excluded by WGPU_ADAPTER_NAME"
                    },
                    a.max_storage_buffer_binding_size,
                    a.max_buffer_size,
                    a.max_storage_buffers_per_shader_stage,
                    a.max_compute_workgroups_per_dimension,
                    a.max_compute_invocations_per_workgroup
                );
            }
            match GpuContext::new(AdapterPref::HardwareOnly) {
                Ok(c) => println!("auto would choose: gpu on {}", c.adapter_label()),
                Err(e) => println!("auto would choose: cpu ({e})"),
            }
            Ok(())
        }
        Cmd::Eval {
            cfg,
            policy,
            episodes,
            seed,
            out,
            no_trajectory,
        } => {
            let config = load(&cfg)?;
            let (backend, ctx) = resolve_backend(cfg.backend)?;
            if episodes == 0 {
                bail!("--episodes must be >= 1");
            }
            let mut pol = policy::baseline(&policy)?;
            report::ensure_dir(&out)?;
            let mut traj = if no_trajectory {
                None
            } else {
                Some(report::AtomicFile::create(&out.join("trajectory.jsonl"))?)
            };
            let mut werr: Option<std::io::Error> = None;
            let mut sink = |b: &[u8]| {
                if let Some(t) = traj.as_mut() {
                    if let Err(e) = std::io::Write::write_all(t.writer(), b) {
                        werr.get_or_insert(e);
                    }
                }
            };
            let eps = match &ctx {
                Some(c) => acp_gpu::gpu::run_episodes_gpu(
                    c,
                    &config,
                    pol.as_mut(),
                    episodes,
                    seed,
                    Some(&mut sink),
                )?,
                None => eval::run_episodes(&config, pol.as_mut(), episodes, seed, Some(&mut sink)),
            };
            if let Some(e) = werr {
                return Err(e).context("writing trajectory.jsonl");
            }
            let pois = {
                let mut env = acp_gpu::env::EnvBatch::new(&config, 1);
                env.reset(&[seed]);
                env.poi_x
                    .iter()
                    .zip(&env.poi_y)
                    .map(|(&x, &y)| [x, y])
                    .collect()
            };
            let doc = report::MetricsFile {
                policy: &policy,
                backend,
                config: &config,
                pois,
                episodes: &eps,
                mean: report::mean_metrics(&eps),
            };
            let json = serde_json::to_vec_pretty(&doc)?;
            if let Some(t) = traj {
                t.commit()?;
            }
            report::write_atomic(&out.join("metrics.json"), &json)?;
            print!("{}", report::table(&policy, &eps));
            println!("wrote {}", out.join("metrics.json").display());
            Ok(())
        }
        Cmd::Nn {
            cmd:
                NnCmd::Dump {
                    cfg,
                    out,
                    arch,
                    batch,
                    seed,
                },
        } => {
            let config = load(&cfg)?;
            resolve_backend(cfg.backend)?;
            let arch: acp_gpu::nn::Arch = arch.parse()?;
            let (n, k) = (config.env.num_uavs as usize, config.env.num_pois as usize);
            acp_gpu::nn::dump::dump(&out, arch, batch, seed, n, k)?;
            println!(
                "wrote {}/{{model,batch,outputs}}.safetensors",
                out.display()
            );
            Ok(())
        }
        Cmd::Bench {
            what,
            cfg,
            envs,
            steps,
            json,
        } => {
            let config = load(&cfg)?;
            let (_, ctx) = resolve_backend(cfg.backend)?;
            if envs == 0 || steps == 0 {
                bail!("--envs and --steps must be >= 1");
            }
            match what.as_str() {
                "env" if ctx.is_some() => {
                    let Some(c) = &ctx else { unreachable!() };
                    let r = acp_gpu::gpu::bench_env_gpu(c, &config, envs, steps, 16)?;
                    if json {
                        println!("{}", serde_json::to_string(&r)?);
                    } else {
                        println!(
                            "env gpu ({}): {} envs x {} UAVs x {} PoIs: {:.0} env-steps/s, {:.3e} links/s \
                             ({} steps in {:.3} s; submit {:.1}%, readback {:.1}%)",
                            r.adapter, r.envs, r.uavs, r.pois, r.env_steps_per_s, r.links_per_s,
                            r.steps, r.seconds, 100.0 * r.submit_share, 100.0 * r.readback_share
                        );
                    }
                    Ok(())
                }
                "env" => {
                    let r = bench::bench_env_cpu(&config, envs, steps);
                    if json {
                        println!("{}", serde_json::to_string(&r)?);
                    } else {
                        println!(
                            "env cpu: {} envs x {} UAVs x {} PoIs: {:.0} env-steps/s, {:.3e} links/s ({} steps in {:.3} s)",
                            r.envs, r.uavs, r.pois, r.env_steps_per_s, r.links_per_s, r.steps, r.seconds
                        );
                    }
                    Ok(())
                }
                "nn" if ctx.is_some() => {
                    let (n, k) = (config.env.num_uavs as usize, config.env.num_pois as usize);
                    let Some(ctx) = ctx.as_ref() else {
                        bail!("no GPU context")
                    };
                    for l in acp_gpu::gpu::nn_net::bench_nn_gpu(ctx, envs, n, k, 1.0)? {
                        println!("{l}");
                    }
                    Ok(())
                }
                "nn" => {
                    let (n, k) = (config.env.num_uavs as usize, config.env.num_pois as usize);
                    let lines = acp_gpu::nn::bench::bench_nn_cpu(
                        acp_gpu::nn::Arch::Transformer,
                        envs,
                        n,
                        k,
                        1.0,
                    )?;
                    for l in lines {
                        println!("{l}");
                    }
                    Ok(())
                }
                other => bail!("unknown benchmark `{other}` (expected env or nn)"),
            }
        }
    }
}
