//! `acp-gpu nn dump`: a seeded model, an observation batch and the network's outputs and
//! gradients written as safetensors, so another framework (PyTorch) can be checked against this
//! implementation tensor by tensor.
//!
//! - `model.safetensors`: actor and critic at their random init (checkpoint format);
//! - `batch.safetensors`: `self_feat`, `nbr_feat`, `nbr_mask`, `poi_feat`, `poi_mask`,
//!   `actions` (shapes of `docs/MODEL.md`; padded slots hold random values so a port that
//!   ignores the masks is caught; agent 0 has every entity masked);
//! - `outputs.safetensors`: `actor_out [B, 2]`, `critic_q [B, 1]` (of the batch's `actions`) and
//!   `grad.<name>` of `L = 0.5 * sum(actor_out^2) + sum(critic_q)` for every parameter.

use super::checkpoint::{save_checkpoint, write_tensors, CheckpointMeta};
use super::{Arch, Net, NetConfig, NnError, Obs, Workspace};
use crate::env::{POI_FEAT, UAV_FEAT};
use crate::report::rundir;
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use std::path::Path;

/// Probability that an entity slot is valid in a dumped batch.
const P_VALID: f64 = 0.6;

/// The largest `--batch` taken: a dump is for checking a port tensor by tensor, and far larger
/// batches overflowed the observation buffers' sizes (a capacity-overflow panic) or aborted on
/// allocation instead of being a user error.
pub const MAX_BATCH: usize = 1 << 16;

/// Writes the three dump files into `out` (created if needed) for `batch` agents of envs with
/// `n_uavs` UAVs and `pois` PoIs. `batch` must be a positive multiple of `n_uavs`.
pub fn dump(
    out: &Path,
    arch: Arch,
    batch: usize,
    seed: u64,
    n_uavs: usize,
    pois: usize,
) -> Result<(), NnError> {
    if n_uavs == 0 || batch == 0 || !batch.is_multiple_of(n_uavs) {
        return Err(NnError::Config(format!(
            "--batch {batch} must be a positive multiple of the UAV count {n_uavs}"
        )));
    }
    if batch > MAX_BATCH {
        return Err(NnError::Config(format!(
            "--batch {batch}: at most {MAX_BATCH} agents"
        )));
    }
    // One writer per directory; the three files become visible together (report::rundir).
    let io = |e: crate::report::ReportError| NnError::Io {
        path: out.display().to_string(),
        reason: e.to_string(),
    };
    let _lock = rundir::lock(out).map_err(io)?;
    rundir::remove_temporaries(out);
    let stage = rundir::Staged::begin(out, &FILES).map_err(io)?;
    let cfg = NetConfig::paper(arch, n_uavs, pois);
    let actor = Net::actor(&cfg)?;
    let critic = Net::critic(&cfg)?;
    let mut rng = StdRng::seed_from_u64(seed);
    let pa: Vec<f32> = actor.init_params(&mut rng);
    let pc: Vec<f32> = critic.init_params(&mut rng);
    let envs = batch / n_uavs;
    let mut obs = Obs::<f32>::random(envs, n_uavs, pois, P_VALID, &mut rng);
    // Agent 0 sees nothing: checks the "no valid entity -> zero attention output" rule.
    obs.nbr_mask[..obs.m].fill(0.0);
    obs.poi_mask[..pois].fill(0.0);
    let actions: Vec<f32> = (0..batch * 2)
        .map(|_| rng.random_range(-1.0f32..1.0))
        .collect();

    let meta = CheckpointMeta {
        net: cfg.clone(),
        config_hash: "nn-dump".into(),
        step: 0,
        safety_margin_slots: None,
    };
    save_checkpoint(
        &stage.path(FILES[0]),
        &[(&actor, &pa), (&critic, &pc)],
        &meta,
    )?;
    let (m, b) = (obs.m, batch);
    write_tensors(
        &stage.path(FILES[1]),
        &[
            ("self_feat".into(), vec![b, UAV_FEAT], &obs.self_feat),
            ("nbr_feat".into(), vec![b, m, UAV_FEAT], &obs.nbr_feat),
            ("nbr_mask".into(), vec![b, m], &obs.nbr_mask),
            ("poi_feat".into(), vec![envs, pois, POI_FEAT], &obs.poi_feat),
            ("poi_mask".into(), vec![b, pois], &obs.poi_mask),
            ("actions".into(), vec![b, 2], &actions),
        ],
        None,
    )?;

    let mut wa = Workspace::new();
    let actor_out = actor.forward(&pa, obs.view(), None, &mut wa)?.to_vec();
    let mut ga = vec![0.0; actor.num_params()];
    // dL/d actor_out = actor_out for L = 0.5 sum(actor_out^2).
    actor.backward(&pa, obs.view(), None, &mut wa, &actor_out, &mut ga, None)?;
    let mut wc = Workspace::new();
    let q = critic
        .forward(&pc, obs.view(), Some(&actions), &mut wc)?
        .to_vec();
    let mut gc = vec![0.0; critic.num_params()];
    let ones = vec![1.0f32; b];
    critic.backward(
        &pc,
        obs.view(),
        Some(&actions),
        &mut wc,
        &ones,
        &mut gc,
        None,
    )?;

    let mut tensors: Vec<(String, Vec<usize>, &[f32])> = vec![
        ("actor_out".into(), vec![b, 2], &actor_out),
        ("critic_q".into(), vec![b, 1], &q),
    ];
    for (net, g) in [(&actor, &ga), (&critic, &gc)] {
        for e in &net.table.entries {
            tensors.push((format!("grad.{}", e.name), e.shape.clone(), &g[e.range()]));
        }
    }
    write_tensors(&stage.path(FILES[2]), &tensors, None)?;
    stage.commit().map_err(io)
}

/// The files of a dump, in commit order.
const FILES: [&str; 3] = [
    "model.safetensors",
    "batch.safetensors",
    "outputs.safetensors",
];
