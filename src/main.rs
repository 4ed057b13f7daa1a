//! The `acp-gpu` command line. CLI only: parsing, dispatch and printing; the work lives in the
//! library. Every error is one line on stderr, and the exit code is one table for every command
//! (docs/RELIABILITY.md): 0 done, 2 bad input, 130 interrupted (SIGINT or SIGTERM), 1 a failure
//! of a valid command (a full disk, a failing stdout, a lost device, training that cannot learn,
//! a sweep run that failed). A closed stdout (`| head`) ends the command quietly with 1.

use acp_gpu::api::{self, Backend};
use acp_gpu::config::Config;
use acp_gpu::gpu::GpuContext;
use acp_gpu::{report, sweep};
use anyhow::Result;
use clap::{Parser, Subcommand, ValueEnum};
use std::io::Write;
use std::path::PathBuf;

/// Exit codes: the one table of docs/RELIABILITY.md.
const EXIT_FAILURE: i32 = 1;
const EXIT_BAD_INPUT: i32 = 2;

/// A result line on stdout could not be written: the command did its work, but its output was
/// lost (`> /dev/full`: ENOSPC; `| head`: EPIPE). Exit 1; quietly when the pipe was closed.
#[derive(Debug, thiserror::Error)]
#[error("writing to stdout: {0}")]
struct StdoutError(std::io::Error);

/// Writes to stdout, an error becoming [`StdoutError`] (`print!` would panic instead).
fn write_stdout(args: std::fmt::Arguments) -> Result<()> {
    std::io::stdout()
        .lock()
        .write_fmt(args)
        .map_err(|e| StdoutError(e).into())
}

/// `print!` that returns the write error from the enclosing function.
macro_rules! out {
    ($($t:tt)*) => { write_stdout(format_args!($($t)*))? };
}

/// `println!` that returns the write error from the enclosing function.
macro_rules! outln {
    ($($t:tt)*) => {{
        write_stdout(format_args!($($t)*))?;
        write_stdout(format_args!("\n"))?
    }};
}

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
    /// Memory the command may take, e.g. 8G (default: 3/4 of the available memory); a config
    /// whose estimate is larger is refused before anything is allocated.
    #[arg(long, value_name = "BYTES", value_parser = acp_gpu::budget::parse_size)]
    max_memory: Option<u64>,
}

#[derive(Subcommand)]
enum Cmd {
    /// Platform, adapters and the backend `auto` would choose.
    Info,
    /// Evaluate a policy for some episodes; writes OUT/metrics.json and OUT/trajectory.jsonl.
    Eval(EvalCmd),
    /// Network utilities (`nn dump`).
    Nn {
        #[command(subcommand)]
        cmd: NnCmd,
    },
    /// Train T-MARL (pre-training + PPO by default; the paper's DDPG with --algo ddpg); writes OUT/config.toml, OUT/log.jsonl,
    /// OUT/checkpoints/ and OUT/best.safetensors, then compares with the baselines.
    Train(TrainCmd),
    /// The trajectory map of Fig. 9 from an eval run directory (needs its trajectory.jsonl);
    /// with --attention --policy ACTOR, the attention map of Fig. 10.
    Render(RenderCmd),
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
    /// Play an episode in the browser: one self-contained HTML page (RUN/view.html) from an eval
    /// run, or from a train run (its best.safetensors played on --seed); several runs side by
    /// side, synchronised; --gif an animated GIF; --dashboard the learning curves of train runs.
    View(ViewCmd),
    /// Run a grid of experiments (method x parameter x seed) from a sweep file, resumably.
    Sweep(SweepCmd),
    /// Throughput benchmarks (one JSON line per measurement with --json).
    Bench {
        /// env | nn | train | gemm (gemm: the FMA peak and the model's matrix products; train: --steps / train.rollout_slots iterations of --algo (default ppo, as `train`), a table of where the time goes; with --backend gpu the rollouts run on the device)
        what: String,
        #[command(flatten)]
        cfg: ConfigArgs,
        #[arg(long, default_value_t = 512)]
        envs: usize,
        /// Slots to time.
        #[arg(long, default_value_t = 256)]
        steps: usize,
        /// `bench train`: the algorithm (ddpg | td3 | sac | trpo | ppo).
        #[arg(long, default_value = "ppo")]
        algo: String,
        #[arg(long)]
        json: bool,
    },
}

// The variant's doc comment is the subcommand's help.
#[derive(clap::Args)]
struct EvalCmd {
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
    /// Also print one row per episode (they are always in metrics.json).
    #[arg(long, short)]
    verbose: bool,
    /// The connectivity safety layer (docs/MODEL.md): on | off [default: what the policy
    /// carries: a trained actor's checkpoint metadata; baselines off].
    #[arg(long, value_parser = ["on", "off"])]
    safety: Option<String>,
}

// The variant's doc comment is the subcommand's help.
#[derive(clap::Args)]
struct RenderCmd {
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
}

// The variant's doc comment is the subcommand's help.
#[derive(clap::Args)]
struct ViewCmd {
    /// Eval run directories (metrics.json + trajectory.jsonl) or train run directories
    /// (config.toml + best.safetensors); several are shown side by side (at most 4).
    #[arg(required = true, num_args = 1..)]
    runs: Vec<PathBuf>,
    /// The page to write [default: RUN/view.html; RUN/compare.html for several runs, in the
    /// first; RUN/dashboard.html with --dashboard].
    #[arg(long)]
    out: Option<PathBuf>,
    /// Episode of an eval run (0-based).
    #[arg(long, default_value_t = 0)]
    episode: usize,
    /// Seed a train run's policy is played on [default: the run's train.eval_seed].
    #[arg(long)]
    seed: Option<u64>,
    /// Learned actor whose attention is shown [default: the run's own policy when it is a
    /// .safetensors file].
    #[arg(long)]
    policy: Option<PathBuf>,
    /// Write the episode as an animated GIF here (instead of the page).
    #[arg(long)]
    gif: Option<PathBuf>,
    /// With --gif: the most frames (every ceil(T / N)-th slot, plus the last).
    #[arg(long, default_value_t = 100, requires = "gif")]
    gif_frames: usize,
    /// The learning curves of train runs (their log.jsonl; mean ± std bands for several) with
    /// the baselines as lines.
    #[arg(long, conflicts_with_all = ["gif", "episode", "seed", "policy"])]
    dashboard: bool,
}

// The variant's doc comment is the subcommand's help.
#[derive(clap::Args)]
struct SweepCmd {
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
}

// The variant's doc comment is the subcommand's help.
#[derive(clap::Args)]
struct DumpCmd {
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
}

// The variant's doc comment is the subcommand's help.
#[derive(clap::Args)]
struct TrainCmd {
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
    /// RL iterations (each: every env plays train.rollout_slots slots, then updates). Default:
    /// 6144 slots per env, 24 episodes (3.1 M env-slots at 512 envs): 384 iterations of the
    /// default 16-slot rollout, 24 of `train.rollout_slots=256`; the measured recipe of
    /// docs/RESULTS.md.
    #[arg(long)]
    iterations: Option<u32>,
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
    /// Also print the closing table per episode (each policy on the trainer's evaluation episodes).
    #[arg(long, short)]
    verbose: bool,
}

#[derive(Subcommand)]
enum NnCmd {
    /// Write OUT/model.safetensors (random init), OUT/batch.safetensors (observations, masks,
    /// actions) and OUT/outputs.safetensors (actor_out, critic_q, grad.* of
    /// L = 0.5 sum(actor_out^2) + sum(critic_q)) to check a port to another framework.
    Dump(DumpCmd),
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
    // Every command ends with 130 on SIGINT / SIGTERM: `train` at its next episode boundary
    // (with a checkpoint), the others at once (their results are committed atomically, so a
    // stopped command leaves the previous result).
    let graceful = matches!(cli.cmd, Cmd::Train(_));
    if let Err(e) = acp_gpu::signal::install(graceful) {
        acp_gpu::note!("error: installing the SIGINT/SIGTERM handlers: {e}");
        std::process::exit(EXIT_FAILURE);
    }
    let r = run(cli).and_then(|()| std::io::stdout().flush().map_err(|e| StdoutError(e).into()));
    if let Err(e) = r {
        let code = exit_code(&e);
        if !is_closed_pipe(&e) {
            // Never `eprintln!`: with stderr closed or full it would panic.
            acp_gpu::note!("error: {}", format!("{e:#}").replace('\n', " "));
        }
        std::process::exit(code);
    }
}

/// Whether `e` is stdout's reader having gone away (`| head`): Unix tools end quietly then.
fn is_closed_pipe(e: &anyhow::Error) -> bool {
    e.downcast_ref::<StdoutError>()
        .is_some_and(|s| s.0.kind() == std::io::ErrorKind::BrokenPipe)
}

/// The exit code of an error: 130 interrupted, 1 a failure of a valid command, else 2.
fn exit_code(e: &anyhow::Error) -> i32 {
    if e.downcast_ref::<StdoutError>().is_some() {
        return EXIT_FAILURE;
    }
    match e.downcast_ref::<api::ApiError>() {
        Some(a) if a.is_interrupted() => acp_gpu::signal::EXIT_INTERRUPTED,
        Some(a) if a.is_failure() => EXIT_FAILURE,
        _ => EXIT_BAD_INPUT,
    }
}

fn load(c: &ConfigArgs) -> Result<Config> {
    if let Some(m) = c.max_memory {
        acp_gpu::budget::set_limit(m);
    }
    Ok(acp_gpu::api::load_config(c.config.as_deref(), &c.sets)?)
}

/// [`load`] with `algo`'s preset under the config file (`started`: pre-training or `--init`).
fn load_train(c: &ConfigArgs, algo: &str, started: bool) -> Result<Config> {
    if let Some(m) = c.max_memory {
        acp_gpu::budget::set_limit(m);
    }
    Ok(acp_gpu::api::load_train_config(
        c.config.as_deref(),
        &c.sets,
        algo,
        started,
    )?)
}

/// [`acp_gpu::api::resolve_backend`] (shared with the Python bindings).
fn resolve_backend(b: Backend) -> Result<(&'static str, Option<GpuContext>)> {
    Ok(acp_gpu::api::resolve_backend(b)?)
}

/// One `bench nn` measurement: the JSON line with `--json`, else a sentence (it used to be
/// JSON either way).
fn print_nn_line(line: &str, json: bool) -> Result<()> {
    let v: serde_json::Value = match serde_json::from_str(line) {
        Ok(v) if !json => v,
        _ => {
            outln!("{line}");
            return Ok(());
        }
    };
    let s = |k: &str| v[k].as_str().unwrap_or("?").to_string();
    if v["bench"] == "roofline" {
        outln!(
            "gemm {} ({} threads, {} x {} x {}): {:.1} GFLOP/s, {:.0}% of the FMA peak",
            s("kernel"),
            v["threads"],
            v["m"],
            v["k"],
            v["n"],
            v["gflops"].as_f64().unwrap_or(f64::NAN),
            100.0 * v["of_peak"].as_f64().unwrap_or(f64::NAN)
        );
        return Ok(());
    }
    outln!(
        "nn {} {} {}: {} agents: {:.0} agents/s, {:.3} GFLOP/s",
        s("backend"),
        s("arch"),
        s("pass"),
        v["agents"],
        v["agents_per_s"].as_f64().unwrap_or(f64::NAN),
        v["gflops"].as_f64().unwrap_or(f64::NAN)
    );
    Ok(())
}

fn info() -> Result<()> {
    let r = api::info();
    outln!("acp-gpu {}", r.version);
    outln!(
        "platform: {} {} ({} CPU threads for rayon)",
        r.os,
        r.arch,
        r.threads
    );
    outln!("backends: cpu (exact reference path), gpu (wgpu)");
    if r.adapters.is_empty() {
        outln!("adapters: none found by wgpu");
    }
    for a in &r.adapters {
        outln!(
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
    match r.auto {
        Ok(label) => outln!("auto would choose: gpu on {label}"),
        Err(e) => outln!("auto would choose: cpu ({e})"),
    }
    Ok(())
}

fn eval(e: EvalCmd) -> Result<()> {
    let opts = api::EvalOptions {
        cfg: load(&e.cfg)?,
        policy: e.policy,
        episodes: e.episodes,
        seed: e.seed,
        out: e.out,
        trajectory: !e.no_trajectory,
        safety: e.safety.as_deref().map(|s| s == "on"),
    };
    let (backend, ctx) = resolve_backend(e.cfg.backend)?;
    let r = api::eval(&opts, ctx.as_ref(), backend)?;
    if e.verbose {
        out!("{}", report::table(&opts.policy, &r.episodes));
    }
    let name = match &r.safety {
        Some(_) => format!("{}+safety", opts.policy),
        None => opts.policy.clone(),
    };
    out!("{}", report::summary_table(&[(name.as_str(), &r.episodes)]));
    if let Some(s) = &r.safety {
        outln!(
            "safety layer (margin {} slot moves): {:.1} UAV actions corrected per episode",
            s.margin_slots,
            s.interventions_per_episode
        );
    }
    outln!("wrote {}", r.metrics_path.display());
    Ok(())
}

fn nn_dump(d: DumpCmd) -> Result<()> {
    let cfg = load(&d.cfg)?;
    resolve_backend(d.cfg.backend)?;
    let r = api::nn_dump(&api::NnDumpOptions {
        cfg,
        out: d.out,
        arch: d.arch,
        batch: d.batch,
        seed: d.seed,
    })?;
    outln!(
        "wrote {}/{{model,batch,outputs}}.safetensors",
        r.dir.display()
    );
    Ok(())
}

fn train(t: TrainCmd) -> Result<()> {
    let verbose = t.verbose;
    let started = api::parse_pretrain(&t.pretrain)? || t.init.is_some();
    let args = api::TrainArgs {
        cfg: load_train(&t.cfg, &t.algo, started)?,
        backend: t.cfg.backend,
        envs: t.envs,
        algo: t.algo,
        arch: t.arch,
        pretrain: t.pretrain,
        iterations: t.iterations,
        seed: t.seed,
        out: t.out,
        resume: t.resume,
        init: t.init,
        progress: std::io::IsTerminal::is_terminal(&std::io::stderr()),
    };
    // Ctrl-C / SIGTERM: stop at the next episode boundary with a checkpoint (exit 130, see
    // `exit_code`); a second one exits at once (acp_gpu::signal).
    let r = api::train(args)?;
    let s = &r.summary;
    // What this call did: a resume runs only the iterations after its checkpoint (none when it
    // is already at --iterations).
    match r.iterations_done {
        0 => outln!(
            "nothing to train: the run already holds {} or more iterations ({:.1} s)",
            r.iterations,
            s.seconds
        ),
        done => outln!(
            "trained {done} iterations in {:.1} s ({:.0} env-steps/s in the RL loop)",
            s.seconds,
            s.loop_env_steps as f64 / s.loop_seconds.max(1e-9)
        ),
    }
    let mut rows = vec![("trained", s.trained.as_slice())];
    rows.extend(s.baselines.iter().map(|(n, e)| (n.as_str(), e.as_slice())));
    if verbose {
        for (name, eps) in &rows {
            out!("{}", report::table(name, eps));
        }
    }
    out!("{}", report::summary_table(&rows));
    outln!("wrote {}", r.best_path.display());
    Ok(())
}

fn render(r: RenderCmd) -> Result<()> {
    let o = api::RenderOptions {
        run_dir: r.run_dir,
        out: r.out,
        episode: r.episode,
        slots: r.slots,
        attention: r.policy.filter(|_| r.attention).map(|p| (p, r.uav)),
    };
    let out = o.out.display();
    match api::render(&o)? {
        api::RenderReport::Attention(d) => {
            let ts: Vec<String> = d.slots.iter().map(|s| s.t.to_string()).collect();
            outln!(
                "wrote {out} (attention of UAV {} at t = {}, episode {}, re-played and checked against the run)",
                d.uav + 1,
                ts.join(", "),
                d.map.episode
            );
        }
        api::RenderReport::Map(d) => outln!(
            "wrote {out} ({}, episode {}, {} UAVs, {} PoIs, ACS {:.3}, fairness {:.3})",
            d.policy,
            d.episode,
            d.paths.len(),
            d.pois.len(),
            d.acs,
            d.fairness
        ),
    }
    Ok(())
}

fn view(c: ViewCmd) -> Result<()> {
    let o = api::ViewOptions {
        runs: c.runs,
        out: c.out,
        episode: c.episode,
        seed: c.seed,
        policy: c.policy,
        gif: c.gif,
        gif_frames: c.gif_frames,
        dashboard: c.dashboard,
    };
    match api::view(&o)? {
        api::ViewReport::Page {
            out,
            bytes,
            panels,
            played,
        } => {
            for p in &played {
                outln!("played the best policy into {}", p.display());
            }
            for p in &panels {
                let att = if p.attention.is_empty() {
                    ""
                } else {
                    ", with attention"
                };
                outln!(
                    "{} seed {}: {} UAVs, {} PoIs, {} slots, ACS {:.4}, fairness {:.4}{att}",
                    p.policy,
                    p.seed,
                    p.n,
                    p.k,
                    p.slots,
                    p.acs[p.slots as usize],
                    p.fairness[p.slots as usize]
                );
            }
            outln!("wrote {} ({:.1} KiB)", out.display(), bytes as f64 / 1024.0);
        }
        api::ViewReport::Gif { out, gif, panel } => outln!(
            "wrote {} ({} frames of {}x{} px, {:.1} KiB; {} seed {})",
            out.display(),
            gif.frames,
            gif.width,
            gif.height,
            gif.bytes as f64 / 1024.0,
            panel.policy,
            panel.seed
        ),
        api::ViewReport::Dashboard { out, curves, runs } => {
            outln!("wrote {} ({curves} curves, {runs} runs)", out.display());
        }
    }
    Ok(())
}

fn plot(o: api::PlotOptions) -> Result<()> {
    let out = o.out.display();
    match api::plot(&o)? {
        api::PlotReport::Results(fig) => outln!(
            "wrote {out} ({} lines over {} = {})",
            fig.lines.len(),
            fig.x_key,
            fig.x_values.join(", ")
        ),
        api::PlotReport::Curves(groups) => {
            let keys: usize = groups.iter().map(|g| g.series.len()).sum();
            outln!("wrote {out} ({keys} curves in {} groups)", groups.len());
        }
    }
    Ok(())
}

fn sweep(c: SweepCmd) -> Result<()> {
    let o = api::SweepOptions {
        file: c.file,
        out: c.out,
        jobs: c.jobs,
        methods: c.methods,
        emit_slurm: c.emit == Some(Emit::Slurm),
        collect: c.collect,
        list: c.list,
        run_index: c.run_index,
        run_name: c.run_name,
        backend: c.backend,
        exe: None,
    };
    match api::sweep(&o)? {
        api::SweepReport::List(runs) => {
            for (index, name, complete) in &runs {
                let state = if *complete { "complete" } else { "" };
                outln!("{index:>4} {name} {state}");
            }
            outln!("{} runs", runs.len());
        }
        api::SweepReport::Slurm { path, tasks } => outln!(
            "wrote {} ({tasks} array tasks); submit with: sbatch {}",
            path.display(),
            path.display()
        ),
        api::SweepReport::Collected {
            done,
            total,
            csv,
            md,
        } => outln!(
            "collected {done} of {total} runs; wrote {} and {}",
            csv.display(),
            md.display()
        ),
        api::SweepReport::Run {
            index,
            name,
            outcome,
        } => match outcome {
            sweep::Outcome::Done { wall_s } => {
                outln!("run {index} ({name}) done in {wall_s:.2} s")
            }
            sweep::Outcome::Skipped => outln!("run {index} ({name}) already complete"),
        },
        api::SweepReport::All {
            report,
            seconds,
            md,
        } => outln!(
            "{} runs done, {} already complete; {seconds:.1} s; wrote {}",
            report.done,
            report.skipped,
            md.display()
        ),
    }
    Ok(())
}

fn bench(o: api::BenchOptions, json: bool) -> Result<()> {
    use api::BenchReport as B;
    let line = match &api::bench(&o)? {
        B::Nn(lines) => {
            for l in lines {
                print_nn_line(l, json)?;
            }
            return Ok(());
        }
        B::EnvGpu(r) if json => serde_json::to_string(r)?,
        B::EnvCpu(r) if json => serde_json::to_string(r)?,
        B::Train(r) if json => serde_json::to_string(r)?,
        B::EnvGpu(r) => format!(
            "env gpu ({}): {} envs x {} UAVs x {} PoIs: {:.0} env-steps/s, {:.3e} links/s \
             ({} steps in {:.3} s; submit {:.1}%, readback {:.1}%)",
            r.adapter, r.envs, r.uavs, r.pois, r.env_steps_per_s, r.links_per_s,
            r.steps, r.seconds, 100.0 * r.submit_share, 100.0 * r.readback_share
        ),
        B::EnvCpu(r) => format!(
            "env cpu: {} envs x {} UAVs x {} PoIs: {:.0} env-steps/s, {:.3e} links/s ({} steps in {:.3} s)",
            r.envs, r.uavs, r.pois, r.env_steps_per_s, r.links_per_s, r.steps, r.seconds
        ),
        B::Train(r) => r.table(),
    };
    outln!("{line}");
    Ok(())
}

fn run(cli: Cli) -> Result<()> {
    match cli.cmd {
        Cmd::Info => info(),
        Cmd::Eval(e) => eval(e),
        Cmd::Nn {
            cmd: NnCmd::Dump(d),
        } => nn_dump(d),
        Cmd::Train(t) => train(t),
        Cmd::Render(r) => render(r),
        Cmd::Plot { log, out } => plot(api::PlotOptions { logs: log, out }),
        Cmd::View(c) => view(c),
        Cmd::Sweep(c) => sweep(c),
        Cmd::Bench {
            what,
            cfg,
            envs,
            steps,
            algo,
            json,
        } => bench(
            api::BenchOptions {
                // `bench train` runs without pre-training.
                cfg: load_train(&cfg, &algo, false)?,
                backend: cfg.backend,
                what,
                envs,
                steps,
                algo,
            },
            json,
        ),
    }
}
