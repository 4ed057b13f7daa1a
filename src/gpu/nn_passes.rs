//! [`NetPasses`] on the device: the learner's forward and backward passes of one network with
//! [`GpuNet`], so every algorithm's update (`crate::train`) runs on `--backend gpu` through the
//! same code as on the CPU.
//!
//! Per pass: the parameters and the batch are uploaded, the outputs (forward) or the parameter
//! gradient and `dL/d actions` (backward) read back in one readback each. A batch larger than
//! one storage binding allows is cut into chunks of envs, each with its own [`GpuNet`] (so a
//! backward finds every chunk's activations); the chunks' gradients are summed on the host in
//! chunk order, so the reduction order is fixed: the same inputs give bit-identical gradients.
//! Device state is cached per batch size (a run uses a handful: minibatch, full rollout, TRPO's
//! subsample).

use super::buffers::Transfers;
use super::nn_net::GpuNet;
use super::{GpuContext, GpuError};
use crate::env::{POI_FEAT, UAV_FEAT};
use crate::nn::attention::AttnDims;
use crate::nn::{Net, NetKind, NetPasses, NnError, ObsRef};
use std::collections::BTreeMap;

fn nn_err(e: GpuError) -> NnError {
    NnError::Device(e.to_string())
}

/// The device passes of one network (and its target copy: the same shape).
pub struct GpuPasses {
    ctx: GpuContext,
    kind: NetKind,
    params: usize,
    /// Chunks of each batch size (envs) seen so far.
    nets: BTreeMap<usize, Vec<GpuNet>>,
    /// Envs of the last forward pass (its activations are what a backward differentiates).
    last: Option<usize>,
    /// Host <-> device traffic of the passes (uploads, readbacks, submissions).
    pub transfers: Transfers,
    grad_tmp: Vec<f32>,
    /// Most envs per [`GpuNet`] ([`max_chunk_envs`] of the device's binding limit).
    pub chunk_envs: usize,
}

/// Largest number of envs of `net` whose every device buffer fits one storage binding of
/// `max_binding` bytes (at least 1).
pub fn max_chunk_envs(net: &Net, max_binding: u64) -> usize {
    let c = &net.cfg;
    let d = c.d_model;
    let dims = |n: usize, de: usize, shared: bool| AttnDims {
        b: c.n_uavs,
        n_uav: c.n_uavs,
        n,
        de,
        d,
        heads: c.heads,
        dh: d / c.heads,
        shared,
    };
    let (u, p) = (
        dims(c.nbr_slots(), c.nbr_dim(), false),
        dims(c.pois, POI_FEAT, true),
    );
    let per_agent = [
        u.cache_stride(),
        u.tmp_stride(),
        p.cache_stride(),
        p.tmp_stride(),
        c.nbr_slots() * c.nbr_dim(),
        net.z_dim() + net.act_in(),
        c.hidden,
        d,
    ]
    .into_iter()
    .max()
    .unwrap_or(1);
    let per_env = (per_agent * c.n_uavs).max(c.pois * POI_FEAT) as u64 * 4;
    (max_binding / per_env.max(1)).max(1) as usize
}

impl GpuPasses {
    /// Device passes of `net` (transformer only) on `ctx`.
    pub fn new(ctx: &GpuContext, net: &Net) -> Result<Self, GpuError> {
        if net.transformer_layers().is_none() {
            return Err(GpuError::Invalid {
                what: "GpuPasses".into(),
                reason: "only the transformer networks run on the device".into(),
            });
        }
        Ok(Self {
            ctx: ctx.clone(),
            kind: net.kind,
            params: net.num_params(),
            nets: BTreeMap::new(),
            last: None,
            transfers: Transfers::default(),
            grad_tmp: Vec::new(),
            chunk_envs: max_chunk_envs(net, ctx.limits.max_storage_buffer_binding_size),
        })
    }

    fn check_net(&self, net: &Net) -> Result<(), NnError> {
        if net.kind != self.kind || net.num_params() != self.params {
            return Err(NnError::Device(format!(
                "network `{}` ({:?}, {} parameters) is not the shape these device passes were built for ({:?}, {})",
                net.prefix,
                net.kind,
                net.num_params(),
                self.kind,
                self.params
            )));
        }
        Ok(())
    }

    /// The chunks (`(first env, envs)`) of a batch of `envs`.
    fn chunks(&self, envs: usize) -> Vec<(usize, usize)> {
        let m = self.chunk_envs.max(1);
        (0..envs.div_ceil(m))
            .map(|i| (i * m, m.min(envs - i * m)))
            .collect()
    }
}

/// Envs `first..first + envs` of `obs`.
fn obs_part<'a>(obs: &ObsRef<'a, f32>, first: usize, envs: usize) -> ObsRef<'a, f32> {
    let (n, m, k) = (obs.n, obs.m, obs.k);
    let per = |v: &'a [f32], per_env: usize| &v[first * per_env..(first + envs) * per_env];
    ObsRef {
        envs,
        self_feat: per(obs.self_feat, n * UAV_FEAT),
        nbr_feat: per(obs.nbr_feat, n * m * obs.nbr_dim),
        nbr_mask: per(obs.nbr_mask, n * m),
        poi_feat: per(obs.poi_feat, k * POI_FEAT),
        poi_mask: per(obs.poi_mask, n * k),
        ..*obs
    }
}

impl NetPasses for GpuPasses {
    fn device(&self) -> &'static str {
        "gpu"
    }

    fn forward(
        &mut self,
        net: &Net,
        params: &[f32],
        obs: ObsRef<'_, f32>,
        actions: Option<&[f32]>,
        out: &mut Vec<f32>,
    ) -> Result<(), NnError> {
        self.check_net(net)?;
        obs.check()?;
        if obs.envs == 0 {
            return Err(NnError::Config("an empty batch".into()));
        }
        let chunks = self.chunks(obs.envs);
        let (n, od, ai) = (obs.n, net.out_dim(), net.act_in());
        if let Some(a) = actions {
            if a.len() != obs.envs * n * ai {
                return Err(NnError::Shape {
                    name: "actions",
                    expected: obs.envs * n * ai,
                    got: a.len(),
                });
            }
        }
        let ctx = self.ctx.clone();
        let list = self.nets.entry(obs.envs).or_default();
        for (i, &(_, e)) in chunks.iter().enumerate() {
            if list.len() <= i {
                list.push(GpuNet::new(&ctx, net, e).map_err(nn_err)?);
            }
        }
        self.last = None;
        out.clear();
        out.resize(obs.envs * n * od, 0.0);
        for (g, &(first, e)) in list.iter_mut().zip(&chunks) {
            let before = g.transfers;
            g.upload_params(&ctx, params).map_err(nn_err)?;
            let act = actions.map(|a| &a[first * n * ai..(first + e) * n * ai]);
            g.upload_obs(&ctx, obs_part(&obs, first, e), act)
                .map_err(nn_err)?;
            g.forward(&ctx).map_err(nn_err)?;
            let o = &mut out[first * n * od..(first + e) * n * od];
            g.read_out(&ctx, o).map_err(nn_err)?;
            add_transfers(&mut self.transfers, before, g.transfers);
            self.transfers.readbacks += 1;
            self.transfers.readback_bytes += (o.len() * 4) as u64;
        }
        self.last = Some(obs.envs);
        Ok(())
    }

    fn backward(
        &mut self,
        net: &Net,
        _params: &[f32],
        obs: ObsRef<'_, f32>,
        _actions: Option<&[f32]>,
        d_out: &[f32],
        grads: &mut [f32],
        mut d_actions: Option<&mut [f32]>,
    ) -> Result<(), NnError> {
        self.check_net(net)?;
        if self.last != Some(obs.envs) {
            return Err(NnError::Config(
                "backward needs a forward pass of this net on the same batch first".into(),
            ));
        }
        let (n, od, ai) = (obs.n, net.out_dim(), net.act_in());
        for (name, expected, got) in [
            ("grads", self.params, grads.len()),
            ("d_out", obs.envs * n * od, d_out.len()),
        ] {
            if expected != got {
                return Err(NnError::Shape {
                    name,
                    expected,
                    got,
                });
            }
        }
        if let Some(da) = d_actions.as_deref() {
            if da.len() != obs.envs * n * ai {
                return Err(NnError::Shape {
                    name: "d_actions",
                    expected: obs.envs * n * ai,
                    got: da.len(),
                });
            }
        }
        let chunks = self.chunks(obs.envs);
        let ctx = self.ctx.clone();
        let list = self
            .nets
            .get_mut(&obs.envs)
            .ok_or_else(|| NnError::Device("no device state for this batch".into()))?;
        self.grad_tmp.resize(self.params, 0.0);
        for (ci, (g, &(first, e))) in list.iter_mut().zip(&chunks).enumerate() {
            let before = g.transfers;
            g.backward(&ctx, &d_out[first * n * od..(first + e) * n * od])
                .map_err(nn_err)?;
            let da = d_actions
                .as_deref_mut()
                .map(|d| &mut d[first * n * ai..(first + e) * n * ai]);
            let into: &mut [f32] = if ci == 0 { grads } else { &mut self.grad_tmp };
            g.read_grads(&ctx, into, da).map_err(nn_err)?;
            if ci > 0 {
                // Fixed order: chunk 0, then 1, ...
                for (o, &v) in grads.iter_mut().zip(&self.grad_tmp) {
                    *o += v;
                }
            }
            add_transfers(&mut self.transfers, before, g.transfers);
            self.transfers.readbacks += 1;
            self.transfers.readback_bytes += ((self.params + e * n * ai) * 4) as u64;
        }
        Ok(())
    }
}

/// Adds the uploads and submissions counted in a [`GpuNet`]'s `transfers` between `before` and
/// `after` to `acc` (the readbacks are counted by the caller, which does them).
pub(crate) fn add_transfers(acc: &mut Transfers, before: Transfers, after: Transfers) {
    acc.uploads += after.uploads - before.uploads;
    acc.upload_bytes += after.upload_bytes - before.upload_bytes;
    acc.submissions += after.submissions - before.submissions;
}
