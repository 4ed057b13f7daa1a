//! `acp_gpu._native`: the batched environment ([`VecEnv`]) and the baseline policies
//! ([`Baseline`]) of the `acp-gpu` crate as Python classes with NumPy arrays.
//!
//! Every user error (config key, backend, action shape, dtype, NaN) is checked here and raised
//! as `ValueError` with the message the CLI prints; the physics runs with the GIL released. The
//! observation buffers written by `observe` are handed to NumPy as they are (`from_vec`, no copy)
//! and a fresh set is allocated for the next slot, so arrays a caller keeps stay valid.

use acp_gpu::api::{self, Backend};
use acp_gpu::config::Config;
use acp_gpu::env::{nbr_slots, EnvBatch, EpisodeMetrics, ObsBatch, POI_FEAT, UAV_FEAT};
use acp_gpu::gpu::{GpuEnv, Part};
use acp_gpu::policy::{self, Policy};
use numpy::{
    dtype, PyArray1, PyArrayDescrMethods, PyArrayDyn, PyArrayMethods, PyUntypedArray,
    PyUntypedArrayMethods,
};
use pyo3::exceptions::{PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyBool, PyBytes, PyDict, PyFloat, PyInt, PyList, PyString};
use std::path::PathBuf;

fn value_err(e: impl std::fmt::Display) -> PyErr {
    PyValueError::new_err(e.to_string())
}

/// The simulation on one backend: the CPU batch, or the device batch with its host mirror.
enum Sim {
    Cpu(Box<EnvBatch>),
    Gpu(Box<GpuEnv>),
}

impl Sim {
    /// The state a policy reads (on the GPU, the mirror downloaded after every slot).
    fn host(&self) -> &EnvBatch {
        match self {
            Sim::Cpu(b) => b,
            Sim::Gpu(g) => &g.host,
        }
    }

    fn reset(&mut self, seeds: &[u64]) -> Result<(), String> {
        match self {
            Sim::Cpu(b) => b.reset(seeds),
            Sim::Gpu(g) => g.reset(seeds).map_err(|e| e.to_string())?,
        }
        Ok(())
    }

    fn step(&mut self, actions: &[f32]) -> Result<(), String> {
        match self {
            Sim::Cpu(b) => b.step(actions),
            Sim::Gpu(g) => {
                g.step(actions).map_err(|e| e.to_string())?;
                // Rewards and what the baselines read (as `eval --backend gpu` does).
                g.download(&[Part::Uavs, Part::Pois])
                    .map_err(|e| e.to_string())?;
            }
        }
        Ok(())
    }

    fn observe(&mut self, obs: &mut ObsBatch) -> Result<(), String> {
        match self {
            Sim::Cpu(b) => b.observe(obs),
            Sim::Gpu(g) => {
                g.observe().map_err(|e| e.to_string())?;
                g.download_obs(obs).map_err(|e| e.to_string())?;
            }
        }
        Ok(())
    }

    fn metrics(&mut self) -> Result<Vec<EpisodeMetrics>, String> {
        match self {
            Sim::Cpu(b) => Ok((0..b.envs).map(|e| b.metrics(e)).collect()),
            Sim::Gpu(g) => g.metrics().map_err(|e| e.to_string()),
        }
    }
}

/// What one `step` produced, built without the GIL and turned into Python objects after.
struct StepOut {
    obs: ObsBatch,
    rewards: Vec<f32>,
    done: bool,
    /// At the end of an episode: its metrics and (with autoreset) the terminal observation.
    end: Option<(Vec<EpisodeMetrics>, Option<ObsBatch>)>,
}

/// E environments of one config stepped in lock-step (docs/PYTHON.md).
#[pyclass(module = "acp_gpu._native")]
struct VecEnv {
    sim: Sim,
    obs: ObsBatch,
    actions: Vec<f32>,
    backend: &'static str,
    envs: usize,
    n: usize,
    k: usize,
    slots: u32,
    autoreset: bool,
    /// Seed of the last `reset`; episode round r of env e uses `seed + r * E + e`.
    seed: u64,
    round: u64,
    /// Counts every reset (manual or automatic), so a policy knows when to reset itself.
    episode: u64,
    needs_reset: bool,
    /// The resolved config, pickled as its TOML text.
    cfg: Config,
    /// Whether a reset has happened (else there is nothing to replay).
    started: bool,
    /// The actions of every slot since the last reset (manual or automatic), `[slots, E, N, 2]`
    /// flattened: replayed after a reset with the same seeds, they rebuild the state exactly
    /// (the env is deterministic), which is how a `VecEnv` pickles (docs/PYTHON.md).
    replay: Vec<f32>,
}

/// The version of the pickled state ([`VecEnv::__reduce__`]).
const PICKLE_VERSION: u32 = 1;

/// A Python override value as the right-hand side of `--set key=value` (TOML syntax).
fn toml_value(v: &Bound<'_, PyAny>) -> PyResult<String> {
    if v.is_instance_of::<PyBool>() {
        return Ok(if v.extract::<bool>()? {
            "true"
        } else {
            "false"
        }
        .into());
    }
    if v.is_instance_of::<PyInt>() {
        return Ok(v.extract::<i64>()?.to_string());
    }
    if v.is_instance_of::<PyFloat>() {
        let f = v.extract::<f64>()?;
        return Ok(format!("{f:?}"));
    }
    if v.is_instance_of::<PyString>() {
        // The text as on the command line (`--set env.layout=clustered`), so errors read the same.
        return v.extract::<String>();
    }
    if let Ok(l) = v.cast::<PyList>() {
        let parts: PyResult<Vec<String>> = l.iter().map(|x| toml_value(&x)).collect();
        return Ok(format!("[{}]", parts?.join(", ")));
    }
    Err(value_err(format!(
        "override value {}: expected bool, int, float, str or a list of them",
        v.repr()?
    )))
}

fn sets_from(overrides: Option<&Bound<'_, PyDict>>) -> PyResult<Vec<String>> {
    let mut sets = Vec::new();
    if let Some(d) = overrides {
        for (k, v) in d.iter() {
            let Ok(key) = k.extract::<String>() else {
                return Err(value_err(format!(
                    "override key {}: expected a str",
                    k.repr()?
                )));
            };
            sets.push(format!("{key}={}", toml_value(&v)?));
        }
    }
    Ok(sets)
}

impl VecEnv {
    fn shapes(&self) -> [(&'static str, Vec<usize>); 5] {
        let (e, n, k) = (self.envs, self.n, self.k);
        let m = nbr_slots(n);
        [
            ("self_feat", vec![e, n, UAV_FEAT]),
            ("nbr_feat", vec![e, n, m, UAV_FEAT]),
            ("nbr_mask", vec![e, n, m]),
            ("poi_feat", vec![e, k, POI_FEAT]),
            ("poi_mask", vec![e, n, k]),
        ]
    }

    /// The observation buffers as a dict of NumPy arrays (ownership moves, no copy).
    fn obs_dict<'py>(&self, py: Python<'py>, obs: ObsBatch) -> PyResult<Bound<'py, PyDict>> {
        let d = PyDict::new(py);
        let bufs = [
            obs.self_feat,
            obs.nbr_feat,
            obs.nbr_mask,
            obs.poi_feat,
            obs.poi_mask,
        ];
        for ((name, shape), buf) in self.shapes().into_iter().zip(bufs) {
            d.set_item(name, PyArray1::from_vec(py, buf).reshape(shape)?)?;
        }
        Ok(d)
    }

    /// Copies `actions` into the scratch buffer after checking type, dtype, shape and values.
    fn take_actions(&mut self, a: &Bound<'_, PyAny>) -> PyResult<()> {
        let want = [self.envs, self.n, 2];
        let Ok(arr) = a.cast::<PyUntypedArray>() else {
            return Err(value_err(format!(
                "actions: expected a numpy float32 array of shape {want:?}, got {} (use np.asarray(a, dtype=np.float32))",
                a.get_type().name()?
            )));
        };
        if !arr.dtype().is_equiv_to(&dtype::<f32>(a.py())) {
            return Err(value_err(format!(
                "actions: dtype {}, expected float32 (use a.astype(np.float32))",
                arr.dtype()
            )));
        }
        if arr.shape() != want {
            return Err(value_err(format!(
                "actions: shape {:?}, expected [num_envs, num_uavs, 2] = {want:?}",
                arr.shape()
            )));
        }
        let arr = a.cast::<PyArrayDyn<f32>>()?.readonly();
        // A copy so the step can run without the GIL while Python threads hold the array.
        match arr.as_slice() {
            Ok(s) => self.actions.copy_from_slice(s),
            Err(_) => {
                for (d, s) in self.actions.iter_mut().zip(arr.as_array().iter()) {
                    *d = *s;
                }
            }
        }
        if let Some(j) = self.actions.iter().position(|v| !v.is_finite()) {
            let (e, i, c) = (j / (2 * self.n), (j / 2) % self.n, j % 2);
            return Err(value_err(format!(
                "actions[{e}, {i}, {c}] = {}: actions must be finite (values outside [-1, 1] are clamped)",
                self.actions[j]
            )));
        }
        Ok(())
    }

    /// The env of a validated config on backend `b`, before its first reset.
    fn build(
        py: Python<'_>,
        cfg: Config,
        num_envs: usize,
        b: Backend,
        autoreset: bool,
    ) -> PyResult<Self> {
        let (name, ctx) = py
            .detach(|| api::resolve_backend(b))
            .map_err(|e| PyRuntimeError::new_err(e.to_string()))?;
        let sim = match ctx {
            None => Sim::Cpu(Box::new(EnvBatch::new(&cfg, num_envs))),
            Some(c) => Sim::Gpu(Box::new(
                py.detach(|| GpuEnv::new(&c, &cfg, num_envs))
                    .map_err(|e| PyRuntimeError::new_err(e.to_string()))?,
            )),
        };
        let (n, k) = (cfg.env.num_uavs as usize, cfg.env.num_pois as usize);
        let slots = cfg.env.slots;
        Ok(Self {
            cfg,
            started: false,
            replay: Vec::new(),
            sim,
            obs: ObsBatch::new(num_envs, n, k),
            actions: vec![0.0; num_envs * n * 2],
            backend: name,
            envs: num_envs,
            n,
            k,
            slots,
            autoreset,
            seed: 0,
            round: 0,
            episode: 0,
            needs_reset: true,
        })
    }

    fn seeds_of_round(&self) -> Vec<u64> {
        let base = self
            .seed
            .wrapping_add(self.round.wrapping_mul(self.envs as u64));
        (0..self.envs as u64)
            .map(|e| base.wrapping_add(e))
            .collect()
    }

    /// One slot without the GIL: step, observe, and at the end of an episode the metrics and,
    /// with autoreset, the next episode's first observation.
    fn step_inner(&mut self) -> Result<StepOut, String> {
        self.sim.step(&self.actions)?;
        self.replay.extend_from_slice(&self.actions);
        let rewards = self.sim.host().reward.clone();
        let done = self.sim.host().t >= self.slots;
        let fresh = || ObsBatch::new(self.envs, self.n, self.k);
        let mut end = None;
        if done {
            let metrics = self.sim.metrics()?;
            if self.autoreset {
                let mut last = fresh();
                self.sim.observe(&mut last)?;
                self.round += 1;
                self.episode += 1;
                let seeds = self.seeds_of_round();
                self.sim.reset(&seeds)?;
                self.replay.clear();
                end = Some((metrics, Some(last)));
            } else {
                self.needs_reset = true;
                end = Some((metrics, None));
            }
        }
        self.sim.observe(&mut self.obs)?;
        let obs = std::mem::replace(&mut self.obs, fresh());
        Ok(StepOut {
            obs,
            rewards,
            done,
            end,
        })
    }

    fn infos<'py>(
        &self,
        py: Python<'py>,
        end: Option<(Vec<EpisodeMetrics>, Option<ObsBatch>)>,
    ) -> PyResult<Bound<'py, PyDict>> {
        let d = PyDict::new(py);
        let Some((m, last)) = end else {
            return Ok(d);
        };
        let col = |f: fn(&EpisodeMetrics) -> f32| -> Vec<f32> { m.iter().map(f).collect() };
        d.set_item("acs", PyArray1::from_vec(py, col(|x| x.acs)))?;
        d.set_item("fairness", PyArray1::from_vec(py, col(|x| x.fairness)))?;
        d.set_item("return", PyArray1::from_vec(py, col(|x| x.ret)))?;
        let failed: Vec<bool> = m.iter().map(|x| x.failed).collect();
        d.set_item("failed", PyArray1::from_vec(py, failed))?;
        let energy: Vec<f32> = m.iter().flat_map(|x| x.energy_used_j.clone()).collect();
        let energy = PyArray1::from_vec(py, energy).reshape([self.envs, self.n])?;
        d.set_item("energy_used_j", energy)?;
        let u = |f: fn(&EpisodeMetrics) -> u32| -> Vec<u32> { m.iter().map(f).collect() };
        d.set_item("out_of_area", PyArray1::from_vec(py, u(|x| x.out_of_area)))?;
        d.set_item("lost", PyArray1::from_vec(py, u(|x| x.lost)))?;
        d.set_item("depleted", PyArray1::from_vec(py, u(|x| x.depleted)))?;
        let seeds: Vec<u64> = m.iter().map(|x| x.seed).collect();
        d.set_item("seed", PyArray1::from_vec(py, seeds))?;
        if let Some(o) = last {
            d.set_item("final_obs", self.obs_dict(py, o)?)?;
        }
        Ok(d)
    }
}

#[pymethods]
impl VecEnv {
    /// `VecEnv(config=None, num_envs=512, backend="cpu", overrides=None, autoreset=True)`.
    #[new]
    #[pyo3(signature = (config=None, num_envs=512, backend="cpu", overrides=None, autoreset=true))]
    fn new(
        py: Python<'_>,
        config: Option<PathBuf>,
        num_envs: i64,
        backend: &str,
        overrides: Option<&Bound<'_, PyDict>>,
        autoreset: bool,
    ) -> PyResult<Self> {
        let sets = sets_from(overrides)?;
        let cfg: Config = api::load_config(config.as_deref(), &sets).map_err(value_err)?;
        // A negative count is a bad value too (a usize argument would raise OverflowError).
        let num_envs = usize::try_from(num_envs).map_err(|_| {
            value_err(format!(
                "num_envs {num_envs}: must be in 1..={}",
                api::MAX_ENVS
            ))
        })?;
        api::check_envs("num_envs", num_envs).map_err(value_err)?;
        let b: Backend = backend.parse().map_err(value_err)?;
        Self::build(py, cfg, num_envs, b, autoreset)
    }

    /// Re-creates a pickled env: the config from its TOML text, then a reset with the recorded
    /// seeds and the recorded actions replayed (docs/PYTHON.md, "Pickling").
    #[staticmethod]
    #[allow(clippy::too_many_arguments)]
    fn _from_state(
        py: Python<'_>,
        version: u32,
        config_toml: &str,
        num_envs: usize,
        backend: &str,
        autoreset: bool,
        seed: u64,
        round: u64,
        episode: u64,
        needs_reset: bool,
        started: bool,
        actions: &[u8],
    ) -> PyResult<Self> {
        if version != PICKLE_VERSION {
            return Err(value_err(format!(
                "pickled VecEnv of version {version}: this acp_gpu reads version {PICKLE_VERSION}"
            )));
        }
        let cfg: Config = toml::from_str(config_toml)
            .map_err(|e| value_err(format!("pickled VecEnv config: {e}")))?;
        cfg.validate().map_err(value_err)?;
        api::check_envs("num_envs", num_envs).map_err(value_err)?;
        let b: Backend = backend.parse().map_err(value_err)?;
        let mut env = Self::build(py, cfg, num_envs, b, autoreset)?;
        let per_slot = num_envs * env.n * 2;
        let whole = actions.len() % (4 * per_slot) == 0;
        if !whole || actions.len() / (4 * per_slot) > env.slots as usize {
            return Err(value_err(format!(
                "pickled VecEnv: {} bytes of actions, not at most {} slots of {per_slot} float32",
                actions.len(),
                env.slots
            )));
        }
        env.seed = seed;
        env.round = round;
        env.episode = episode;
        if started {
            env.replay = actions
                .chunks_exact(4)
                .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                .collect();
            let seeds = env.seeds_of_round();
            // What `reset` and every `step` since did, in order (observations included, as the
            // GPU backend computes them on the device).
            py.detach(|| -> Result<(), String> {
                env.sim.reset(&seeds)?;
                env.sim.observe(&mut env.obs)?;
                for a in env.replay.chunks_exact(per_slot) {
                    env.sim.step(a)?;
                    env.sim.observe(&mut env.obs)?;
                }
                Ok(())
            })
            .map_err(PyRuntimeError::new_err)?;
        }
        env.started = started;
        env.needs_reset = needs_reset;
        Ok(env)
    }

    /// Pickling (and `copy.deepcopy`): the config's TOML text, the seeds and the actions since
    /// the last reset, replayed by `_from_state` on unpickling.
    fn __reduce__<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let text = self.cfg.to_toml();
        // A config that does not come back the same would rebuild another env: refuse instead.
        if toml::from_str::<Config>(&text).ok().as_ref() != Some(&self.cfg) {
            return Err(PyRuntimeError::new_err(
                "VecEnv: the config does not round-trip through TOML, so it cannot be pickled",
            ));
        }
        let bytes: Vec<u8> = self.replay.iter().flat_map(|v| v.to_le_bytes()).collect();
        let rebuild = py.import("acp_gpu._pickle")?.getattr("rebuild_vecenv")?;
        let args = (
            PICKLE_VERSION,
            text,
            self.envs,
            self.backend,
            self.autoreset,
            self.seed,
            self.round,
            self.episode,
            self.needs_reset,
            self.started,
            PyBytes::new(py, &bytes),
        );
        Ok((rebuild, args).into_pyobject(py)?.into_any())
    }

    /// Starts an episode in every env, env `e` from episode seed `seed + e`; returns the
    /// observations.
    #[pyo3(signature = (seed=0))]
    fn reset<'py>(&mut self, py: Python<'py>, seed: u64) -> PyResult<Bound<'py, PyDict>> {
        self.seed = seed;
        self.round = 0;
        self.episode += 1;
        self.needs_reset = false;
        self.started = true;
        self.replay.clear();
        let seeds = self.seeds_of_round();
        let obs = py
            .detach(|| -> Result<ObsBatch, String> {
                self.sim.reset(&seeds)?;
                self.sim.observe(&mut self.obs)?;
                Ok(std::mem::replace(
                    &mut self.obs,
                    ObsBatch::new(self.envs, self.n, self.k),
                ))
            })
            .map_err(PyRuntimeError::new_err)?;
        self.obs_dict(py, obs)
    }

    /// One slot of every env with `actions` (float32 `[num_envs, num_uavs, 2]` in `[-1, 1]`):
    /// `(obs, rewards [E, N], dones [E], infos)`.
    #[allow(clippy::type_complexity)]
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        actions: &Bound<'py, PyAny>,
    ) -> PyResult<(
        Bound<'py, PyDict>,
        Bound<'py, PyAny>,
        Bound<'py, PyAny>,
        Bound<'py, PyDict>,
    )> {
        if self.needs_reset {
            return Err(value_err(
                "step before reset: call reset(seed) first (the episode is over or never started)",
            ));
        }
        self.take_actions(actions)?;
        let out = py
            .detach(|| self.step_inner())
            .map_err(PyRuntimeError::new_err)?;
        let rewards = PyArray1::from_vec(py, out.rewards)
            .reshape([self.envs, self.n])?
            .into_any();
        let dones = PyArray1::from_vec(py, vec![out.done; self.envs]).into_any();
        let infos = self.infos(py, out.end)?;
        Ok((self.obs_dict(py, out.obs)?, rewards, dones, infos))
    }

    /// Metrics of the running episodes so far (the same keys as the `infos` of the last slot).
    fn metrics<'py>(&mut self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let m = py
            .detach(|| self.sim.metrics())
            .map_err(PyRuntimeError::new_err)?;
        self.infos(py, Some((m, None)))
    }

    /// Shapes of the observation arrays, by name.
    fn obs_shapes<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let d = PyDict::new(py);
        for (name, shape) in self.shapes() {
            d.set_item(name, shape)?;
        }
        Ok(d)
    }

    #[getter]
    fn num_envs(&self) -> usize {
        self.envs
    }
    /// N, the UAVs (agents) of each env.
    #[getter]
    fn num_uavs(&self) -> usize {
        self.n
    }
    /// K, the PoIs of each env.
    #[getter]
    fn num_pois(&self) -> usize {
        self.k
    }
    /// Neighbour slots per agent, `max(N - 1, 1)`.
    #[getter]
    fn num_nbr_slots(&self) -> usize {
        nbr_slots(self.n)
    }
    /// T, the slots of an episode.
    #[getter]
    fn slots(&self) -> u32 {
        self.slots
    }
    /// Slots played in the current episode.
    #[getter]
    fn t(&self) -> u32 {
        self.sim.host().t
    }
    /// `cpu` or `gpu`: the backend that runs.
    #[getter]
    fn backend(&self) -> &'static str {
        self.backend
    }
    #[getter]
    fn autoreset(&self) -> bool {
        self.autoreset
    }
    /// Episode seeds of the running episodes, `[E]`.
    #[getter]
    fn seeds<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<u64>> {
        PyArray1::from_slice(py, &self.sim.host().seeds)
    }
}

/// A baseline (`random`, `acs-first`, `f-first`, `astar`) or a trained actor
/// (`PATH.safetensors`) bound to one [`VecEnv`]; calling it returns the actions of the env's
/// current state, `[num_envs, num_uavs, 2]` float32.
#[pyclass(module = "acp_gpu._native")]
struct Baseline {
    /// A mutex because a Python class must be `Sync`; calls are serialised by the borrow anyway.
    policy: std::sync::Mutex<Box<dyn Policy>>,
    env: Py<VecEnv>,
    /// The env episode counter at this policy's last reset.
    episode: Option<u64>,
    name: String,
}

#[pymethods]
impl Baseline {
    /// `safety`: the connectivity safety layer (docs/MODEL.md); `None` = what the policy
    /// carries (a trained actor's checkpoint metadata; baselines none), as `eval` does.
    #[new]
    #[pyo3(signature = (name, env, safety=None))]
    fn new(name: &str, env: Py<VecEnv>, safety: Option<bool>, py: Python<'_>) -> PyResult<Self> {
        let (n, k) = {
            let e = env.borrow(py);
            (e.n, e.k)
        };
        let (policy, _) = policy::by_name_safe(name, n, k, safety).map_err(value_err)?;
        Ok(Self {
            policy: std::sync::Mutex::new(policy),
            env,
            episode: None,
            name: name.to_string(),
        })
    }

    /// The actions for the env's current state (the observation argument, if given, is
    /// ignored: baselines read the state, as DESIGN.md section 2 describes).
    #[pyo3(signature = (obs=None))]
    fn __call__<'py>(
        &mut self,
        py: Python<'py>,
        obs: Option<&Bound<'py, PyAny>>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let _ = obs;
        let env = self.env.borrow(py);
        if env.needs_reset {
            return Err(value_err(
                "the env has no running episode: call env.reset(seed) first",
            ));
        }
        let host = env.sim.host();
        let mut actions = vec![0f32; env.envs * env.n * 2];
        let reset = self.episode != Some(env.episode);
        let mut guard = self
            .policy
            .lock()
            .map_err(|_| PyRuntimeError::new_err("the policy panicked in an earlier call"))?;
        let policy = &mut **guard;
        py.detach(|| {
            if reset {
                policy.reset(host);
            }
            policy.act(host, &mut actions);
        });
        self.episode = Some(env.episode);
        Ok(PyArray1::from_vec(py, actions)
            .reshape([env.envs, env.n, 2])?
            .into_any())
    }

    #[getter]
    fn name(&self) -> &str {
        &self.name
    }
}

/// The per-episode metrics of one row of the closing table, as lists by key.
fn episodes_dict<'py>(py: Python<'py>, eps: &[EpisodeMetrics]) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("acs", eps.iter().map(|e| e.acs).collect::<Vec<_>>())?;
    d.set_item(
        "fairness",
        eps.iter().map(|e| e.fairness).collect::<Vec<_>>(),
    )?;
    d.set_item("failed", eps.iter().map(|e| e.failed).collect::<Vec<_>>())?;
    d.set_item("lost", eps.iter().map(|e| e.lost).collect::<Vec<_>>())?;
    d.set_item("return", eps.iter().map(|e| e.ret).collect::<Vec<_>>())?;
    d.set_item("seed", eps.iter().map(|e| e.seed).collect::<Vec<_>>())?;
    Ok(d)
}

/// `acp-gpu train` (`acp_gpu::api::train`) with the GIL released; `acp_gpu.train` wraps it
/// (progress callback, result object). Returns a dict of what the run did: `run_dir`,
/// `best_path`, `iterations`, `iterations_done`, `seconds`, `best_score`, `table` (the closing
/// table as the CLI prints it) and `rows` (`[(policy, {key: per-episode list})]`, `trained`
/// first, then the baselines).
#[pyfunction]
#[pyo3(signature = (config=None, overrides=None, out=None, algo="ppo", envs=512, iterations=None, seed=0, pretrain=true, backend="cpu", arch="transformer", init=None))]
#[allow(clippy::too_many_arguments)]
fn train<'py>(
    py: Python<'py>,
    config: Option<PathBuf>,
    overrides: Option<&Bound<'py, PyDict>>,
    out: Option<PathBuf>,
    algo: &str,
    envs: i64,
    iterations: Option<i64>,
    seed: u64,
    pretrain: bool,
    backend: &str,
    arch: &str,
    init: Option<PathBuf>,
) -> PyResult<Bound<'py, PyDict>> {
    let sets = sets_from(overrides)?;
    let started = pretrain || init.is_some();
    let cfg: Config =
        api::load_train_config(config.as_deref(), &sets, algo, started).map_err(value_err)?;
    let envs = usize::try_from(envs)
        .map_err(|_| value_err(format!("envs {envs}: must be in 1..={}", api::MAX_ENVS)))?;
    let iterations = iterations
        .map(|i| {
            u32::try_from(i)
                .map_err(|_| value_err(format!("iterations {i}: must be in 1..={}", u32::MAX)))
        })
        .transpose()?;
    let backend: Backend = backend.parse().map_err(value_err)?;
    let args = api::TrainArgs {
        cfg,
        backend,
        envs,
        algo: algo.to_string(),
        arch: arch.to_string(),
        pretrain: if pretrain { "on" } else { "off" }.to_string(),
        iterations,
        seed,
        out,
        resume: None,
        init,
        progress: false,
    };
    let r = py.detach(|| api::train(args)).map_err(|e| match e {
        // Device failures as `VecEnv` raises them; every other error is a bad argument or run
        // directory, with the message the CLI prints.
        api::ApiError::Gpu(_)
        | api::ApiError::Device(_)
        | api::ApiError::Train(acp_gpu::train::TrainError::Gpu(_)) => {
            PyRuntimeError::new_err(e.to_string())
        }
        e => value_err(e),
    })?;
    let s = &r.summary;
    let d = PyDict::new(py);
    let run_dir = r.best_path.parent().map(PathBuf::from).unwrap_or_default();
    d.set_item("run_dir", run_dir)?;
    d.set_item("best_path", &r.best_path)?;
    d.set_item("iterations", r.iterations)?;
    d.set_item("iterations_done", r.iterations_done)?;
    d.set_item("seconds", s.seconds)?;
    d.set_item("best_score", s.best_score)?;
    let mut rows = vec![("trained", s.trained.as_slice())];
    rows.extend(s.baselines.iter().map(|(n, e)| (n.as_str(), e.as_slice())));
    d.set_item("table", acp_gpu::report::summary_table(&rows))?;
    let list = PyList::empty(py);
    for (name, eps) in &rows {
        list.append((*name, episodes_dict(py, eps)?))?;
    }
    d.set_item("rows", list)?;
    Ok(d)
}

#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<VecEnv>()?;
    m.add_class::<Baseline>()?;
    m.add_function(wrap_pyfunction!(train, m)?)?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add("MAX_ENVS", api::MAX_ENVS)?;
    Ok(())
}
