//! The `acp-gpu` command line. CLI only: parsing, dispatch and printing; the work lives in the
//! library. Every error is one line on stderr and exit code 2.

use acp_gpu::api::Backend;
use acp_gpu::config::Config;
use acp_gpu::gpu::{AdapterPref, GpuContext};
use acp_gpu::{bench, report, sweep};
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
enum Emit {
    Slurm,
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
        /// random | acs-first | f-first | astar | PATH.safetensors (a trained actor)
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
    /// Train T-MARL (pre-training + PPO by default; the paper's DDPG with --algo ddpg); writes OUT/config.toml, OUT/log.jsonl,
    /// OUT/checkpoints/ and OUT/best.safetensors, then compares with the baselines.
    Train {
        #[command(flatten)]
        cfg: ConfigArgs,
        /// Parallel environments.
        #[arg(long, default_value_t = 512)]
        envs: usize,
        /// ppo | ddpg | td3 | sac | trpo
        #[arg(long, default_value = "ppo")]
        algo: String,
        /// transformer | mlp
        #[arg(long, default_value = "transformer")]
        arch: String,
        /// on | off: baseline-assisted pre-training (behaviour cloning + TD(1) critic).
        #[arg(long, default_value = "on")]
        pretrain: String,
        /// RL iterations (each: every env plays train.rollout_slots slots, then updates). The
        /// default, 384 = 24 episodes of 512 envs (3.1 M env-slots), is the measured recipe of
        /// docs/RESULTS.md (about 15 min for PPO on 2 cores).
        #[arg(long, default_value_t = 384)]
        iterations: u32,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Run directory [default: runs/train].
        #[arg(long)]
        out: Option<PathBuf>,
        /// Continue the run in this directory from its last checkpoint (same arguments).
        #[arg(long)]
        resume: Option<PathBuf>,
        /// Start from a trained checkpoint (its actor, and its critic / value function when the
        /// file has one) instead of pre-training, e.g. to fine-tune on another layout.
        #[arg(long)]
        init: Option<PathBuf>,
    },
    /// The trajectory map of Fig. 9 from an eval run directory (needs its trajectory.jsonl);
    /// with --attention --policy ACTOR, the attention map of Fig. 10.
    Render {
        /// Directory written by `eval` (metrics.json + trajectory.jsonl).
        run_dir: PathBuf,
        /// Output figure; the format comes from the extension: .svg or .png.
        #[arg(long)]
        out: PathBuf,
        /// Episode to draw (0-based).
        #[arg(long, default_value_t = 0)]
        episode: usize,
        /// Slots at which coverage circles are drawn, e.g. 1,64,256 (default: the last slot);
        /// with --attention, one panel per slot.
        #[arg(long, value_delimiter = ',')]
        slots: Vec<u32>,
        /// Fig. 10: one UAV's attention weights over PoIs and UAVs, re-played with --policy.
        #[arg(long, requires = "policy")]
        attention: bool,
        /// With --attention: the trained actor the run was evaluated with (PATH.safetensors).
        #[arg(long, requires = "attention")]
        policy: Option<PathBuf>,
        /// With --attention: the UAV whose attention is drawn (1-based, as in the legends).
        #[arg(long, default_value_t = 1, requires = "attention")]
        uav: usize,
    },
    /// Learning curves (Fig. 14) from a trainer's log.jsonl (one row of panels per group), or
    /// a sweep's results.csv as Figs. 11-12 (ACS and fairness against the swept parameter).
    Plot {
        /// The trainer's OUT/log.jsonl, or a sweep's OUT/results.csv; several logs (e.g. one
        /// per training seed) give the RL curves' mean ± std band against env-steps.
        #[arg(required = true, num_args = 1..)]
        log: Vec<PathBuf>,
        /// Output figure: .svg or .png.
        #[arg(long)]
        out: PathBuf,
    },
    /// Run a grid of experiments (method x parameter x seed) from a sweep file, resumably.
    Sweep {
        /// Sweep file, e.g. configs/sweeps/uavs.toml.
        file: PathBuf,
        /// Sweep directory: runs/NAME/ per run, results.csv, results.md.
        #[arg(long)]
        out: PathBuf,
        /// Runs in parallel (each run is a subprocess; the cores are shared out among them).
        #[arg(long, default_value_t = 1)]
        jobs: usize,
        /// Only these methods of the file (comma-separated).
        #[arg(long, value_delimiter = ',')]
        methods: Vec<String>,
        /// Write a job script instead of running: slurm (OUT/sweep.slurm, one array task per run).
        #[arg(long, value_enum)]
        emit: Option<Emit>,
        /// Build results.csv / results.md from the finished runs, run nothing.
        #[arg(long)]
        collect: bool,
        /// Print the grid (index and name of every run), run nothing.
        #[arg(long)]
        list: bool,
        /// Run only run I of the grid (what each Slurm task does).
        #[arg(long, value_name = "I")]
        run_index: Option<usize>,
        /// With --run-index: the name the run must have (guards against an edited sweep file).
        #[arg(long, requires = "run_index")]
        run_name: Option<String>,
        /// cpu | gpu | auto, passed to every run (env ACP_BACKEND).
        #[arg(long, value_enum, env = "ACP_BACKEND", default_value = "auto")]
        backend: Backend,
    },
    /// Throughput benchmarks (one JSON line per measurement with --json).
    Bench {
        /// env | nn | train (train: --steps / train.rollout_slots iterations of --algo (default ddpg); with --backend gpu the rollouts run on the device)
        what: String,
        #[command(flatten)]
        cfg: ConfigArgs,
        #[arg(long, default_value_t = 512)]
        envs: usize,
        /// Slots to time.
        #[arg(long, default_value_t = 256)]
        steps: usize,
        /// `bench train`: the algorithm (ddpg | td3 | sac | trpo | ppo).
        #[arg(long, default_value = "ddpg")]
        algo: String,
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

/// Mesa's Vulkan drivers print "error: XDG_RUNTIME_DIR is invalid or not set" on every
/// adapter probe when the variable is missing (headless machines, CI). Give them a private
/// directory so a user's terminal only shows this program's own errors.
fn quiet_vulkan_loader() {
    if std::env::var_os("XDG_RUNTIME_DIR").is_some() {
        return;
    }
    #[cfg(unix)]
    let uid = {
        use std::os::unix::fs::MetadataExt;
        std::fs::metadata("/proc/self")
            .map(|m| m.uid())
            .unwrap_or(0)
    };
    #[cfg(not(unix))]
    let uid = 0;
    let dir = std::env::temp_dir().join(format!("acp-gpu-xdg-{uid}"));
    if std::fs::create_dir_all(&dir).is_ok() {
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            let _ = std::fs::set_permissions(&dir, std::fs::Permissions::from_mode(0o700));
        }
        // Single-threaded here: nothing else reads the environment concurrently.
        std::env::set_var("XDG_RUNTIME_DIR", &dir);
    }
}

fn main() {
    quiet_vulkan_loader();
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

/// [`acp_gpu::api::resolve_backend`] (shared with the Python bindings).
fn resolve_backend(b: Backend) -> Result<(&'static str, Option<GpuContext>)> {
    Ok(acp_gpu::api::resolve_backend(b)?)
}

/// The trainer's backend: as [`resolve_backend`] (`auto` = a hardware GPU if present, else the
/// CPU; with a GPU, the library falls back to the CPU where the run cannot use it), except that
/// `--backend gpu --arch mlp` is refused before an adapter is opened (the device network is
/// transformer-only).
fn train_backend(b: Backend, arch: acp_gpu::nn::Arch) -> Result<acp_gpu::train::TrainBackend> {
    use acp_gpu::train::TrainBackend;
    if let Some(why) = acp_gpu::train::rollout::device_refuses(arch).filter(|_| b == Backend::Gpu) {
        bail!("--backend gpu: {why}; use --backend cpu or --arch transformer");
    }
    Ok(match resolve_backend(b)? {
        (_, Some(c)) if b == Backend::Auto => TrainBackend::Auto(Box::new(c)),
        (_, Some(c)) => {
            if c.is_software() {
                eprintln!(
                    "note: training on the software adapter {} (slower than --backend cpu here)",
                    c.info.name
                );
            }
            TrainBackend::Gpu(Box::new(c))
        }
        (_, None) => TrainBackend::Cpu,
    })
}

fn check_envs(envs: usize) -> Result<()> {
    Ok(acp_gpu::api::check_envs("--envs", envs)?)
}

/// One `bench nn` measurement: the JSON line with `--json`, else a sentence (it used to be
/// JSON either way).
fn print_nn_line(line: &str, json: bool) {
    let v: serde_json::Value = match serde_json::from_str(line) {
        Ok(v) if !json => v,
        _ => return println!("{line}"),
    };
    let s = |k: &str| v[k].as_str().unwrap_or("?").to_string();
    println!(
        "nn {} {} {}: {} agents: {:.0} agents/s, {:.3} GFLOP/s",
        s("backend"),
        s("arch"),
        s("pass"),
        v["agents"],
        v["agents_per_s"].as_f64().unwrap_or(f64::NAN),
        v["gflops"].as_f64().unwrap_or(f64::NAN)
    );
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
            let opts = acp_gpu::api::EvalOptions {
                cfg: load(&cfg)?,
                policy,
                episodes,
                seed,
                out,
                trajectory: !no_trajectory,
            };
            let (backend, ctx) = resolve_backend(cfg.backend)?;
            let r = acp_gpu::api::eval(&opts, ctx.as_ref(), backend)?;
            print!("{}", report::table(&opts.policy, &r.episodes));
            println!("wrote {}", r.metrics_path.display());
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
        Cmd::Train {
            cfg,
            envs,
            algo,
            arch,
            pretrain,
            iterations,
            seed,
            out,
            resume,
            init,
        } => {
            let config = load(&cfg)?;
            let algo = acp_gpu::train::Algo::parse(&algo).with_context(|| {
                format!("--algo `{algo}`: expected ddpg, td3, sac, trpo or ppo")
            })?;
            let arch: acp_gpu::nn::Arch =
                arch.parse().map_err(|e| anyhow::anyhow!("--arch: {e}"))?;
            let pretrain = match pretrain.as_str() {
                "on" => true,
                "off" => false,
                other => bail!("--pretrain `{other}`: expected on or off"),
            };
            if iterations == 0 {
                bail!("--iterations must be >= 1");
            }
            check_envs(envs)?;
            let backend = train_backend(cfg.backend, arch)?;
            let (out, resume) = match (resume, out) {
                // `--out` used to be ignored silently next to `--resume`.
                (Some(dir), Some(o)) if o != dir => bail!(
                    "--out {} and --resume {} name different directories; --resume continues the run in place",
                    o.display(),
                    dir.display()
                ),
                (Some(dir), _) => (dir, true),
                (None, o) => (o.unwrap_or_else(|| PathBuf::from("runs/train")), false),
            };
            let opts = acp_gpu::train::TrainOptions {
                cfg: config,
                envs,
                algo,
                arch,
                pretrain,
                iterations,
                seed,
                out: out.clone(),
                resume,
                progress: std::io::IsTerminal::is_terminal(&std::io::stderr()),
                backend,
                init,
            };
            // Ctrl-C / SIGTERM: stop at the next episode boundary with a checkpoint (exit 130);
            // a second one exits at once (acp_gpu::signal).
            acp_gpu::signal::install().context("installing the SIGINT/SIGTERM handlers")?;
            let s = match acp_gpu::train::train(&opts) {
                Err(e @ acp_gpu::train::TrainError::Interrupted { .. }) => {
                    eprintln!("{e}");
                    std::process::exit(acp_gpu::signal::EXIT_INTERRUPTED);
                }
                r => r?,
            };
            // What this call did: a resume runs only the iterations after its checkpoint (none
            // when it is already at --iterations).
            let per_iter = (envs as u64 * opts.cfg.train.rollout_slots as u64).max(1);
            match s.loop_env_steps / per_iter {
                0 => println!(
                    "nothing to train: the run already holds {iterations} or more iterations ({:.1} s)",
                    s.seconds
                ),
                done => println!(
                    "trained {done} iterations in {:.1} s ({:.0} env-steps/s in the RL loop)",
                    s.seconds,
                    s.loop_env_steps as f64 / s.loop_seconds.max(1e-9)
                ),
            }
            print!("{}", report::table("trained", &s.trained));
            for (name, eps) in &s.baselines {
                print!("{}", report::table(name, eps));
            }
            println!("wrote {}", out.join("best.safetensors").display());
            Ok(())
        }
        Cmd::Render {
            run_dir,
            out,
            episode,
            slots,
            attention: true,
            policy: Some(policy),
            uav,
        } => {
            let opts = report::attention::AttentionOptions {
                policy,
                episode,
                uav,
                slots,
            };
            let d = report::attention::render_attention(&run_dir, &out, &opts)?;
            let ts: Vec<String> = d.slots.iter().map(|s| s.t.to_string()).collect();
            println!(
                "wrote {} (attention of UAV {} at t = {}, episode {}, re-played and checked against the run)",
                out.display(),
                d.uav + 1,
                ts.join(", "),
                d.map.episode
            );
            Ok(())
        }
        Cmd::Render {
            run_dir,
            out,
            episode,
            slots,
            ..
        } => {
            let opts = report::render::RenderOptions { episode, slots };
            let d = report::render::render(&run_dir, &out, &opts)?;
            println!(
                "wrote {} ({}, episode {}, {} UAVs, {} PoIs, ACS {:.3}, fairness {:.3})",
                out.display(),
                d.policy,
                d.episode,
                d.paths.len(),
                d.pois.len(),
                d.acs,
                d.fairness
            );
            Ok(())
        }
        Cmd::Plot { log, out }
            if log
                .iter()
                .any(|l| l.extension().is_some_and(|e| e == "csv")) =>
        {
            let [log] = log.as_slice() else {
                bail!("plot: give one sweep results.csv at a time");
            };
            let fig = report::plot::plot_results(log, &out)?;
            println!(
                "wrote {} ({} lines over {} = {})",
                out.display(),
                fig.lines.len(),
                fig.x_key,
                fig.x_values.join(", ")
            );
            Ok(())
        }
        Cmd::Plot { log, out } => {
            let groups = match log.as_slice() {
                [one] => report::plot::plot(one, &out)?,
                many => report::plot::plot_runs(many, &out)?,
            };
            let keys: usize = groups.iter().map(|g| g.series.len()).sum();
            println!(
                "wrote {} ({} curves in {} groups)",
                out.display(),
                keys,
                groups.len()
            );
            Ok(())
        }
        Cmd::Sweep {
            file,
            out,
            jobs,
            methods,
            emit,
            collect,
            list,
            run_index,
            run_name,
            backend,
        } => {
            if jobs == 0 {
                bail!("--jobs must be >= 1");
            }
            let modes = [emit.is_some(), collect, list, run_index.is_some()];
            if modes.iter().filter(|&&m| m).count() > 1 {
                bail!("--emit, --collect, --list and --run-index exclude each other");
            }
            let sw = sweep::Sweep::load(&file, &methods)?;
            // `train --backend gpu --arch mlp` is refused, so such runs would all fail after
            // everything else had run: say so before anything runs.
            if backend == Backend::Gpu && !list && !collect {
                let mlp = sw.runs.iter().find(|r| {
                    run_index.is_none_or(|i| i == r.index)
                        && matches!(r.kind, sweep::MethodKind::Learned { arch: "mlp", .. })
                });
                if let Some(r) = mlp {
                    bail!(
                        "--backend gpu: method `{}` trains an mlp actor, which runs on the cpu backend only; use --backend auto or cpu, or leave it out with --methods",
                        r.method
                    );
                }
            }
            let exec = sweep::Exec {
                exe: std::env::current_exe().context("locating the acp-gpu binary")?,
                out: out.clone(),
                backend: backend.name().to_string(),
                jobs,
            };
            if list {
                for r in &sw.runs {
                    let state = if sweep::is_complete(&out, r) {
                        "complete"
                    } else {
                        ""
                    };
                    println!("{:>4} {} {state}", r.index, r.name);
                }
                println!("{} runs", sw.runs.len());
            } else if let Some(Emit::Slurm) = emit {
                let p = sweep::emit_slurm(&sw, &exec, &methods)?;
                println!(
                    "wrote {} ({} array tasks); submit with: sbatch {}",
                    p.display(),
                    sw.runs.len(),
                    p.display()
                );
            } else if collect {
                let cells = sweep::write_tables(&sw, &out)?;
                let done: usize = cells.iter().map(|c| c.runs.len()).sum();
                println!(
                    "collected {done} of {} runs; wrote {} and {}",
                    sw.runs.len(),
                    out.join("results.csv").display(),
                    out.join("results.md").display()
                );
            } else if let Some(i) = run_index {
                let (run, o) = sweep::run_index(&sw, &exec, i, run_name.as_deref())?;
                match o {
                    sweep::Outcome::Done { wall_s } => {
                        println!("run {i} ({}) done in {wall_s:.2} s", run.name)
                    }
                    sweep::Outcome::Skipped => {
                        println!("run {i} ({}) already complete", run.name)
                    }
                }
            } else {
                let t = std::time::Instant::now();
                let rep = sweep::run_all(&sw, &exec)?;
                println!(
                    "{} runs done, {} already complete; {:.1} s; wrote {}",
                    rep.done,
                    rep.skipped,
                    t.elapsed().as_secs_f64(),
                    out.join("results.md").display()
                );
            }
            Ok(())
        }
        Cmd::Bench {
            what,
            cfg,
            envs,
            steps,
            algo,
            json,
        } => {
            let config = load(&cfg)?;
            let algo = acp_gpu::train::Algo::parse(&algo).with_context(|| {
                format!("--algo `{algo}`: expected ddpg, td3, sac, trpo or ppo")
            })?;
            let (_, ctx) = resolve_backend(cfg.backend)?;
            if envs == 0 || steps == 0 {
                bail!("--envs and --steps must be >= 1");
            }
            check_envs(envs)?;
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
                        print_nn_line(&l, json);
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
                        print_nn_line(&l, json);
                    }
                    Ok(())
                }
                "train" => {
                    let backend = match ctx {
                        Some(c) => acp_gpu::train::TrainBackend::Gpu(Box::new(c)),
                        None => acp_gpu::train::TrainBackend::Cpu,
                    };
                    let iters = (steps as u32 / config.train.rollout_slots).max(1);
                    let r = bench::bench_train(&config, envs, iters, algo, &backend)?;
                    if json {
                        println!("{}", serde_json::to_string(&r)?);
                    } else {
                        println!(
                            "train {} ({}, {}): {} envs: {:.0} env-steps/s, {:.1} updates/s of {} agents ({} iterations in {:.2} s; rollouts {:.1}% of the time); learner on {}: {:.2} updates/s, {:.0} agents/s",
                            r.backend, r.adapter, r.algo, r.envs, r.env_steps_per_s, r.updates_per_s, r.agents_per_update, r.iterations, r.seconds, 100.0 * r.rollout_share,
                            r.update_device, r.learner_updates_per_s, r.learner_agents_per_s
                        );
                    }
                    Ok(())
                }
                other => bail!("unknown benchmark `{other}` (expected env, nn or train)"),
            }
        }
    }
}
