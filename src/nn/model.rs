//! Actor, critic and value networks over a batch of agents: encoder (attention or `mlp`) and a
//! two-layer head, forward and backward, threads over fixed chunks of agents.
//!
//! Determinism: agents are cut into chunks of [`CHUNK`] agents whatever the thread count; each
//! chunk accumulates its own parameter gradient, and chunks are summed in chunk order. So the
//! same inputs give bit-identical gradients on 1 or 64 threads.

use super::attention::any_valid;
use super::attention::{transpose_entities, Attention, AttnCache, MAX_HEADS};
use super::gemm::{linear_grad_rows, linear_input_grad_rows, linear_rows, Mat, MatMut};
use super::linear::{relu, relu_backward, Linear};
use super::params::{init_params, Init, ParamTable};
use super::{Arch, NetConfig, NnError, ObsRef, Real};
use crate::env::{POI_FEAT, UAV_FEAT};
use rayon::prelude::*;

/// Agents per work unit (and per gradient accumulator). Fixed, so results do not depend on the
/// number of threads.
pub const CHUNK: usize = 128;

/// Action dimension (`a in [-1, 1]^2`, DESIGN.md section 1).
pub const ACT_DIM: usize = 2;

/// What a network computes from the encoding `z`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum NetKind {
    /// `tanh(fc2(relu(fc1(z))))`: mean action `[B, 2]`.
    Actor,
    /// `fc2(relu(fc1(concat(z, a))))`: `Q(s, a)`, `[B]`.
    Critic,
    /// `fc2(relu(fc1(z)))`: `V(s)`, `[B]`.
    Value,
}

// Both variants live once per network, never in bulk: the size difference does not matter.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, PartialEq)]
enum Encoder {
    Transformer {
        q: Linear,
        s: Linear,
        uav: Attention,
        poi: Attention,
    },
    Mlp {
        fc: Linear,
    },
}

/// Offsets of every layer of a transformer network in its parameter vector.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TransformerLayers {
    pub q: Linear,
    pub s: Linear,
    pub uav: Attention,
    pub poi: Attention,
    pub fc1: Linear,
    pub fc2: Linear,
}

/// Offsets of one agent's cached activations.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
struct CacheLayout {
    q: usize,
    zpre: usize,
    u_ebar: usize,
    u_o: usize,
    u_alpha: usize,
    p_ebar: usize,
    p_o: usize,
    p_alpha: usize,
    h1pre: usize,
    out: usize,
    stride: usize,
}

/// One agent's cached activations, split into named slices (the batched layers address the
/// rest, `zpre`, `h1pre`, `out`, as strided rows of the chunk).
#[allow(dead_code)]
struct AgentCache<'a, T> {
    q: &'a mut [T],
    zpre: &'a mut [T],
    u_ebar: &'a mut [T],
    u_o: &'a mut [T],
    u_alpha: &'a mut [T],
    p_ebar: &'a mut [T],
    p_o: &'a mut [T],
    p_alpha: &'a mut [T],
    h1pre: &'a mut [T],
    out: &'a mut [T],
}

/// The shape of one network: config, parameter table and layer offsets. Parameters are a flat
/// `Vec<T>` of length `net.table.len` kept by the caller.
#[derive(Debug, Clone, PartialEq)]
pub struct Net {
    pub cfg: NetConfig,
    pub kind: NetKind,
    /// Name prefix of every tensor (`actor`, `critic`, ...).
    pub prefix: String,
    pub table: ParamTable,
    inits: Vec<Init>,
    enc: Encoder,
    fc1: Linear,
    fc2: Linear,
    log_std: Option<usize>,
    z_dim: usize,
    act_in: usize,
    out_dim: usize,
    cl: CacheLayout,
    scratch_len: usize,
}

struct Builder {
    prefix: String,
    table: ParamTable,
    inits: Vec<Init>,
}

impl Builder {
    fn linear(&mut self, name: &str, inp: usize, out: usize) -> Linear {
        let p = &self.prefix;
        let w = self
            .table
            .push(format!("{p}.{name}.weight"), vec![out, inp]);
        let b = self.table.push(format!("{p}.{name}.bias"), vec![out]);
        self.inits.push(Init::Uniform { fan_in: inp });
        self.inits.push(Init::Uniform { fan_in: inp });
        Linear { w, b, inp, out }
    }

    fn attention(&mut self, name: &str, d_e: usize, cfg: &NetConfig) -> Attention {
        let d = cfg.d_model;
        Attention {
            k: self.linear(&format!("enc.{name}.k"), d_e, d),
            v: self.linear(&format!("enc.{name}.v"), d_e, d),
            o: self.linear(&format!("enc.{name}.o"), d, d),
            d_e,
            heads: cfg.heads,
            dh: d / cfg.heads,
        }
    }
}

impl Net {
    /// The actor (`prefix` `actor`), with `actor.log_std` when `cfg.log_std`.
    pub fn actor(cfg: &NetConfig) -> Result<Self, NnError> {
        Self::new(cfg, NetKind::Actor, "actor")
    }

    /// The Q critic (`prefix` `critic`).
    pub fn critic(cfg: &NetConfig) -> Result<Self, NnError> {
        Self::new(cfg, NetKind::Critic, "critic")
    }

    /// A network of `kind` whose tensors are named `{prefix}.*` (e.g. `critic2` for TD3).
    pub fn new(cfg: &NetConfig, kind: NetKind, prefix: &str) -> Result<Self, NnError> {
        cfg.validate()?;
        if cfg.nbr_actions && kind != NetKind::Critic {
            return Err(NnError::Config(
                "only a Q critic reads its neighbours' actions (nbr_actions)".into(),
            ));
        }
        if cfg.heads > MAX_HEADS {
            return Err(NnError::Config(format!("at most {MAX_HEADS} heads")));
        }
        let mut bld = Builder {
            prefix: prefix.to_string(),
            table: ParamTable::default(),
            inits: Vec::new(),
        };
        let (m, k, d, hid) = (cfg.nbr_slots(), cfg.pois, cfg.d_model, cfg.hidden);
        let (enc, z_dim) = match cfg.arch {
            Arch::Transformer => {
                let q = bld.linear("enc.q", UAV_FEAT, d);
                let s = bld.linear("enc.self", UAV_FEAT, d);
                let uav = bld.attention("uav", cfg.nbr_dim(), cfg);
                let poi = bld.attention("poi", POI_FEAT, cfg);
                (Encoder::Transformer { q, s, uav, poi }, 3 * d)
            }
            Arch::Mlp => {
                let fc = bld.linear("enc.fc", cfg.flat_obs_len(), hid);
                (Encoder::Mlp { fc }, hid)
            }
        };
        let (act_in, out_dim) = match kind {
            NetKind::Actor => (0, ACT_DIM),
            NetKind::Critic => (ACT_DIM, 1),
            NetKind::Value => (0, 1),
        };
        let fc1 = bld.linear("fc1", z_dim + act_in, hid);
        let fc2 = bld.linear("fc2", hid, out_dim);
        let log_std = if kind == NetKind::Actor && cfg.log_std {
            let o = bld.table.push(format!("{prefix}.log_std"), vec![ACT_DIM]);
            bld.inits.push(Init::Const(0.0));
            Some(o)
        } else {
            None
        };
        let heads = cfg.heads;
        let mut cl = CacheLayout::default();
        let mut at = 0;
        let mut take = |n: usize| {
            let o = at;
            at += n;
            o
        };
        let tr = cfg.arch == Arch::Transformer;
        let t = |n: usize| if tr { n } else { 0 };
        cl.q = take(t(d));
        cl.zpre = take(z_dim);
        cl.u_ebar = take(t(heads * cfg.nbr_dim()));
        cl.u_o = take(t(d));
        cl.u_alpha = take(t(heads * m));
        cl.p_ebar = take(t(heads * POI_FEAT));
        cl.p_o = take(t(d));
        cl.p_alpha = take(t(heads * k));
        cl.h1pre = take(hid);
        cl.out = take(out_dim);
        cl.stride = take(0);
        let flat = if tr { 0 } else { cfg.flat_obs_len() };
        // Per chunk: the batch matrices of [`ChunkScratch`] (CHUNK rows each), then one score
        // per entity slot (the softmax backward's ds) and the flat observation of one agent.
        let rows = 2 * (z_dim + act_in) + 2 * hid + out_dim + 4 * d;
        let scratch_len = CHUNK * rows + m.max(k) + flat;
        Ok(Self {
            cfg: cfg.clone(),
            kind,
            prefix: prefix.to_string(),
            table: bld.table,
            inits: bld.inits,
            enc,
            fc1,
            fc2,
            log_std,
            z_dim,
            act_in,
            out_dim,
            cl,
            scratch_len,
        })
    }

    /// The layers of a transformer network (`None` for `mlp`), for the GPU path.
    pub fn transformer_layers(&self) -> Option<TransformerLayers> {
        match &self.enc {
            Encoder::Transformer { q, s, uav, poi } => Some(TransformerLayers {
                q: *q,
                s: *s,
                uav: *uav,
                poi: *poi,
                fc1: self.fc1,
                fc2: self.fc2,
            }),
            Encoder::Mlp { .. } => None,
        }
    }

    /// Number of parameters.
    pub fn num_params(&self) -> usize {
        self.table.len
    }

    /// Outputs per agent (2 for the actor, 1 for critics).
    pub fn out_dim(&self) -> usize {
        self.out_dim
    }

    /// Action inputs per agent (2 for a Q critic, else 0).
    pub fn act_in(&self) -> usize {
        self.act_in
    }

    /// Width of the encoding `z` (96 for the paper's transformer).
    pub fn z_dim(&self) -> usize {
        self.z_dim
    }

    /// Range of `actor.log_std` in the parameter (and gradient) vector, when present. The
    /// backward pass leaves its gradient 0: the algorithm that uses it adds its own term.
    pub fn log_std_range(&self) -> Option<std::ops::Range<usize>> {
        self.log_std.map(|o| o..o + ACT_DIM)
    }

    /// Fresh parameters, PyTorch `nn.Linear` default init, tensors drawn in table order.
    pub fn init_params<T: Real>(&self, rng: &mut impl rand::Rng) -> Vec<T> {
        let mut p = vec![T::ZERO; self.table.len];
        init_params(&self.table, &self.inits, rng, &mut p);
        p
    }

    fn split_cache<'a, T>(&self, c: &'a mut [T]) -> AgentCache<'a, T> {
        let cl = &self.cl;
        let (q, r) = c.split_at_mut(cl.zpre - cl.q);
        let (zpre, r) = r.split_at_mut(cl.u_ebar - cl.zpre);
        let (u_ebar, r) = r.split_at_mut(cl.u_o - cl.u_ebar);
        let (u_o, r) = r.split_at_mut(cl.u_alpha - cl.u_o);
        let (u_alpha, r) = r.split_at_mut(cl.p_ebar - cl.u_alpha);
        let (p_ebar, r) = r.split_at_mut(cl.p_o - cl.p_ebar);
        let (p_o, r) = r.split_at_mut(cl.p_alpha - cl.p_o);
        let (p_alpha, r) = r.split_at_mut(cl.h1pre - cl.p_alpha);
        let (h1pre, r) = r.split_at_mut(cl.out - cl.h1pre);
        let out = &mut r[..self.out_dim];
        AgentCache {
            q,
            zpre,
            u_ebar,
            u_o,
            u_alpha,
            p_ebar,
            p_o,
            p_alpha,
            h1pre,
            out,
        }
    }

    fn check_inputs<T: Real>(
        &self,
        obs: &ObsRef<'_, T>,
        actions: Option<&[T]>,
    ) -> Result<(), NnError> {
        obs.check()?;
        let shape = |name, expected, got| {
            if expected == got {
                Ok(())
            } else {
                Err(NnError::Shape {
                    name,
                    expected,
                    got,
                })
            }
        };
        shape("obs.n_uavs", self.cfg.n_uavs, obs.n)?;
        shape("obs.pois", self.cfg.pois, obs.k)?;
        shape("obs.nbr_slots", self.cfg.nbr_slots(), obs.m)?;
        shape("obs.nbr_dim", self.cfg.nbr_dim(), obs.nbr_dim)?;
        let b = obs.agents();
        match actions {
            Some(a) => shape("actions", b * self.act_in, a.len()),
            None => shape("actions", self.act_in, 0),
        }
    }

    /// Builds the flattened, masked observation of the `mlp` encoder (masked entities read 0,
    /// so padding cannot leak into the output).
    fn flat_obs<T: Real>(&self, obs: &ObsRef<'_, T>, b: usize, x: &mut [T]) {
        let (m, k) = (obs.m, obs.k);
        x[..UAV_FEAT].copy_from_slice(&obs.self_feat[b * UAV_FEAT..(b + 1) * UAV_FEAT]);
        let mut at = UAV_FEAT;
        let nd = obs.nbr_dim;
        for j in 0..m {
            let mk = obs.nbr_mask[b * m + j];
            let src = &obs.nbr_feat[(b * m + j) * nd..(b * m + j + 1) * nd];
            for (d, &s) in x[at..at + nd].iter_mut().zip(src) {
                *d = if mk > T::from_f64(0.5) { s } else { T::ZERO };
            }
            at += nd;
        }
        let e = b / obs.n;
        for j in 0..k {
            let mk = obs.poi_mask[b * k + j];
            let src = &obs.poi_feat[(e * k + j) * POI_FEAT..(e * k + j + 1) * POI_FEAT];
            for (d, &s) in x[at..at + POI_FEAT].iter_mut().zip(src) {
                *d = if mk > T::from_f64(0.5) { s } else { T::ZERO };
            }
            at += POI_FEAT;
        }
    }

    /// Forward pass of one chunk of `nb` agents from `first`: the per-agent attention, every
    /// linear layer as a product over the chunk's rows ([`gemm`]).
    #[inline(always)]
    fn chunk_forward<T: Real>(&self, j: &FwdChunk<'_, '_, T>, cache: &mut [T], scratch: &mut [T]) {
        let (stride, cl) = (self.cl.stride, self.cl);
        let nb = cache.len() / stride;
        let (first, pt, obs) = (j.first, j.pt, j.obs);
        let (zd, ai, hid, od) = (self.z_dim, self.act_in, self.cfg.hidden, self.out_dim);
        let zx = zd + ai;
        let sc = ChunkScratch::split(self, scratch);
        let w = |l: &Linear| &j.p[l.w..l.w + l.inp * l.out];
        let b = |l: &Linear| &j.p[l.b..l.b + l.out];
        match &self.enc {
            Encoder::Transformer { q, s: sl, uav, poi } => {
                let d = self.cfg.d_model;
                let (m, k, nd) = (obs.m, obs.k, obs.nbr_dim);
                let s = Mat::rows(&obs.self_feat[first * UAV_FEAT..], nb, UAV_FEAT, UAV_FEAT);
                linear_rows(
                    s,
                    w(q),
                    b(q),
                    MatMut::rows(&mut cache[cl.q..], nb, d, stride),
                );
                linear_rows(
                    s,
                    w(sl),
                    b(sl),
                    MatMut::rows(&mut cache[cl.zpre..], nb, d, stride),
                );
                let (nbr_t, poi_t) = j.ent;
                for (att, at, o_cache) in [(uav, d, cl.u_o), (poi, 2 * d, cl.p_o)] {
                    for (r, ac) in cache.chunks_mut(stride).enumerate() {
                        let bi = first + r;
                        let c = self.split_cache(ac);
                        let (ent, mask, cache) = if at == d {
                            (
                                &nbr_t[bi * m * nd..(bi + 1) * m * nd],
                                &obs.nbr_mask[bi * m..(bi + 1) * m],
                                AttnCache {
                                    ebar: c.u_ebar,
                                    o: c.u_o,
                                    alpha: c.u_alpha,
                                },
                            )
                        } else {
                            let e = bi / obs.n;
                            (
                                &poi_t[e * k * POI_FEAT..(e + 1) * k * POI_FEAT],
                                &obs.poi_mask[bi * k..(bi + 1) * k],
                                AttnCache {
                                    ebar: c.p_ebar,
                                    o: c.p_o,
                                    alpha: c.p_alpha,
                                },
                            )
                        };
                        let seen = att.forward(j.p, pt, c.q, ent, mask, cache);
                        sc.valid[r] = if seen { T::ONE } else { T::ZERO };
                        sc.o[r * d..(r + 1) * d].copy_from_slice(&ac[o_cache..o_cache + d]);
                    }
                    // att = W_o o + b_o, and 0 for an agent that sees no entity of the type.
                    linear_rows(
                        Mat::rows(sc.o, nb, d, d),
                        w(&att.o),
                        b(&att.o),
                        MatMut::rows(&mut cache[cl.zpre + at..], nb, d, stride),
                    );
                    for r in 0..nb {
                        if sc.valid[r] == T::ZERO {
                            let z = r * stride + cl.zpre + at;
                            cache[z..z + d].fill(T::ZERO);
                        }
                    }
                }
            }
            Encoder::Mlp { fc } => {
                for (r, ac) in cache.chunks_mut(stride).enumerate() {
                    let flat = &mut sc.flat[..fc.inp];
                    self.flat_obs(obs, first + r, flat);
                    fc.forward_sparse(pt, flat, &mut ac[cl.zpre..cl.zpre + zd]);
                }
            }
        }
        // Head: out = [tanh] fc2(relu(fc1([relu(z), a]))).
        self.head_input(j.actions, first, cache, sc.x);
        linear_rows(
            Mat::rows(sc.x, nb, zx, zx),
            w(&self.fc1),
            b(&self.fc1),
            MatMut::rows(&mut cache[cl.h1pre..], nb, hid, stride),
        );
        for (r, h) in sc.h1.chunks_mut(hid).take(nb).enumerate() {
            h.copy_from_slice(&cache[r * stride + cl.h1pre..r * stride + cl.h1pre + hid]);
            relu(h);
        }
        linear_rows(
            Mat::rows(sc.h1, nb, hid, hid),
            w(&self.fc2),
            b(&self.fc2),
            MatMut::rows(&mut cache[cl.out..], nb, od, stride),
        );
        if self.kind == NetKind::Actor {
            for ac in cache.chunks_mut(stride) {
                for v in &mut ac[cl.out..cl.out + od] {
                    *v = v.tanh();
                }
            }
        }
    }

    /// `x = [relu(z), a]` of the chunk's agents, rows of `z_dim + act_in`.
    #[inline(always)]
    fn head_input<T: Real>(&self, actions: &[T], first: usize, cache: &[T], x: &mut [T]) {
        let (stride, zd, ai) = (self.cl.stride, self.z_dim, self.act_in);
        let zx = zd + ai;
        for (r, ac) in cache.chunks(stride).enumerate() {
            let xr = &mut x[r * zx..(r + 1) * zx];
            xr[..zd].copy_from_slice(&ac[self.cl.zpre..self.cl.zpre + zd]);
            relu(&mut xr[..zd]);
            let bi = first + r;
            xr[zd..].copy_from_slice(&actions[bi * ai..(bi + 1) * ai]);
        }
    }

    /// Backward pass of one chunk: the chunk's parameter gradient into `gt` (transposed
    /// layout, overwritten), `dL/d actions` into `dact`.
    #[inline(always)]
    fn chunk_backward<T: Real>(
        &self,
        j: &BwdChunk<'_, '_, T>,
        cache: &mut [T],
        scratch: &mut [T],
        gt: &mut [T],
        dact: &mut [T],
    ) {
        let (stride, cl) = (self.cl.stride, self.cl);
        let nb = cache.len() / stride;
        let (first, pt, obs) = (j.first, j.pt, j.obs);
        let (zd, ai, hid, od) = (self.z_dim, self.act_in, self.cfg.hidden, self.out_dim);
        let zx = zd + ai;
        let sc = ChunkScratch::split(self, scratch);
        let w = |l: &Linear| &j.p[l.w..l.w + l.inp * l.out];
        gt.fill(T::ZERO);
        // Linear `l`'s transposed weight gradient and its bias gradient, apart.
        fn grads<'g, T>(gt: &'g mut [T], l: &Linear) -> (&'g mut [T], &'g mut [T]) {
            // Every table puts a layer's bias right after its weight.
            debug_assert_eq!(l.b, l.w + l.inp * l.out);
            let (wg, bg) = gt[l.w..l.b + l.out].split_at_mut(l.inp * l.out);
            (wg, bg)
        }
        // Head.
        let dpre = &mut sc.dpre[..nb * od];
        dpre.copy_from_slice(&j.d_out[..nb * od]);
        for (r, dp) in dpre.chunks_mut(od).enumerate() {
            if self.kind == NetKind::Actor {
                let out = &cache[r * stride + cl.out..r * stride + cl.out + od];
                for (d, &y) in dp.iter_mut().zip(out) {
                    *d *= T::ONE - y * y;
                }
            }
        }
        for (r, h) in sc.h1.chunks_mut(hid).take(nb).enumerate() {
            h.copy_from_slice(&cache[r * stride + cl.h1pre..r * stride + cl.h1pre + hid]);
            relu(h);
        }
        let dpre_m = Mat::rows(&sc.dpre[..nb * od], nb, od, od);
        let (gw, gb) = grads(gt, &self.fc2);
        linear_grad_rows(Mat::rows(sc.h1, nb, hid, hid), dpre_m, gw, gb);
        linear_input_grad_rows(dpre_m, w(&self.fc2), MatMut::rows(sc.dh1, nb, hid, hid));
        for (r, dh) in sc.dh1.chunks_mut(hid).take(nb).enumerate() {
            relu_backward(
                &cache[r * stride + cl.h1pre..r * stride + cl.h1pre + hid],
                dh,
            );
        }
        self.head_input(j.actions, first, cache, sc.x);
        let dh1_m = Mat::rows(&sc.dh1[..nb * hid], nb, hid, hid);
        let (gw, gb) = grads(gt, &self.fc1);
        linear_grad_rows(Mat::rows(sc.x, nb, zx, zx), dh1_m, gw, gb);
        linear_input_grad_rows(dh1_m, w(&self.fc1), MatMut::rows(sc.dx, nb, zx, zx));
        for (r, dxr) in sc.dx.chunks_mut(zx).take(nb).enumerate() {
            dact[r * ai..(r + 1) * ai].copy_from_slice(&dxr[zd..]);
            relu_backward(
                &cache[r * stride + cl.zpre..r * stride + cl.zpre + zd],
                &mut dxr[..zd],
            );
        }
        match &self.enc {
            Encoder::Transformer { q, s: sl, uav, poi } => {
                let d = self.cfg.d_model;
                let (m, k, nd) = (obs.m, obs.k, obs.nbr_dim);
                let s = Mat::rows(&obs.self_feat[first * UAV_FEAT..], nb, UAV_FEAT, UAV_FEAT);
                let (gw, gb) = grads(gt, sl);
                linear_grad_rows(s, Mat::rows(&sc.dx[..], nb, d, zx), gw, gb);
                sc.dq[..nb * d].fill(T::ZERO);
                let (nbr_t, poi_t) = j.ent;
                for (att, at) in [(uav, d), (poi, 2 * d)] {
                    // d att, 0 for an agent that sees no entity of the type (its output is a
                    // constant 0: no gradient to W_o, b_o or anything before).
                    for r in 0..nb {
                        let bi = first + r;
                        let valid = if at == d {
                            any_valid(&obs.nbr_mask[bi * m..(bi + 1) * m])
                        } else {
                            any_valid(&obs.poi_mask[bi * k..(bi + 1) * k])
                        };
                        let src = &sc.dx[r * zx + at..r * zx + at + d];
                        let dst = &mut sc.datt[r * d..(r + 1) * d];
                        if valid {
                            dst.copy_from_slice(src);
                        } else {
                            dst.fill(T::ZERO);
                        }
                    }
                    let o_at = if at == d { cl.u_o } else { cl.p_o };
                    let datt = Mat::rows(&sc.datt[..nb * d], nb, d, d);
                    let (gw, gb) = grads(gt, &att.o);
                    linear_grad_rows(Mat::rows(&cache[o_at..], nb, d, stride), datt, gw, gb);
                    linear_input_grad_rows(datt, w(&att.o), MatMut::rows(sc.o, nb, d, d));
                    for (r, ac) in cache.chunks_mut(stride).enumerate() {
                        let bi = first + r;
                        let c = self.split_cache(ac);
                        let dq = &mut sc.dq[r * d..(r + 1) * d];
                        let dout = &sc.o[r * d..(r + 1) * d];
                        // Neighbours are per agent, PoIs per env.
                        let (ent, mask, cached) = if at == d {
                            (
                                &nbr_t[bi * m * nd..(bi + 1) * m * nd],
                                &obs.nbr_mask[bi * m..(bi + 1) * m],
                                (&*c.u_ebar, &*c.u_alpha),
                            )
                        } else {
                            let e = bi / obs.n;
                            (
                                &poi_t[e * k * POI_FEAT..(e + 1) * k * POI_FEAT],
                                &obs.poi_mask[bi * k..(bi + 1) * k],
                                (&*c.p_ebar, &*c.p_alpha),
                            )
                        };
                        att.backward(j.p, pt, c.q, ent, mask, dout, cached, gt, dq, sc.ds);
                    }
                }
                let (gw, gb) = grads(gt, q);
                linear_grad_rows(s, Mat::rows(&sc.dq[..nb * d], nb, d, d), gw, gb);
            }
            Encoder::Mlp { fc } => {
                for r in 0..nb {
                    let flat = &mut sc.flat[..fc.inp];
                    self.flat_obs(obs, first + r, flat);
                    fc.acc_grad(gt, flat, &sc.dx[r * zx..r * zx + zd]);
                }
            }
        }
    }

    /// Forward pass over all agents of `obs` (`actions` `[B, 2]` for a Q critic, else `None`).
    /// Returns the outputs `[B, out_dim]` and keeps the activations in `ws` for
    /// [`Net::backward`].
    pub fn forward<'w, T: Real>(
        &self,
        params: &[T],
        obs: ObsRef<'_, T>,
        actions: Option<&[T]>,
        ws: &'w mut Workspace<T>,
    ) -> Result<&'w [T], NnError> {
        self.prepare(params, &obs, actions, ws)?;
        let b = obs.agents();
        let (stride, od) = (self.cl.stride, self.out_dim);
        let pt = &ws.pt;
        let ent = (&ws.nbr_t[..], &ws.poi_t[..]);
        let actions = actions.unwrap_or(&[]);
        ws.cache
            .par_chunks_mut(CHUNK * stride)
            .zip(ws.scratch.par_chunks_mut(self.scratch_len))
            .enumerate()
            .for_each(|(ci, (cache, scratch))| {
                let job = FwdChunk {
                    net: self,
                    p: params,
                    pt,
                    obs: &obs,
                    actions,
                    ent,
                    first: ci * CHUNK,
                };
                dispatch_fwd(&job, cache, scratch);
            });
        for (bi, o) in ws.out.chunks_mut(od).enumerate() {
            let at = bi * stride + self.cl.out;
            o.copy_from_slice(&ws.cache[at..at + od]);
        }
        ws.forward_agents = Some(b);
        Ok(&ws.out)
    }

    /// What a forward pass needs before its chunks: the inputs checked, `ws` sized, the
    /// parameters transposed and (Transformer) the entities feature-major.
    fn prepare<T: Real>(
        &self,
        params: &[T],
        obs: &ObsRef<'_, T>,
        actions: Option<&[T]>,
        ws: &mut Workspace<T>,
    ) -> Result<(), NnError> {
        self.check_inputs(obs, actions)?;
        if params.len() != self.table.len {
            return Err(NnError::Shape {
                name: "params",
                expected: self.table.len,
                got: params.len(),
            });
        }
        ws.ensure(self, obs.agents(), obs);
        self.table.transpose_into(params, &mut ws.pt);
        if self.cfg.arch == Arch::Transformer {
            // The entities feature-major, the layout the attention's loops over slots read; the
            // backward pass reuses them.
            let (m, k, nd) = (obs.m, obs.k, obs.nbr_dim);
            let per = CHUNK * m * nd;
            ws.nbr_t
                .par_chunks_mut(per)
                .zip(obs.nbr_feat.par_chunks(per))
                .for_each(|(t, f)| transpose_entities(f, m, nd, t));
            let per = 16 * k * POI_FEAT;
            ws.poi_t
                .par_chunks_mut(per)
                .zip(obs.poi_feat.par_chunks(per))
                .for_each(|(t, f)| transpose_entities(f, k, POI_FEAT, t));
        }
        Ok(())
    }

    /// Backward pass after [`Net::forward`] on the same `params`, `obs` and `actions`: from
    /// `d_out = dL/d out` (`[B, out_dim]`) writes (overwrites) `grads = dL/d params`, summed over
    /// the batch, and, when asked, `d_actions = dL/d actions` (`[B, 2]`, Q critics: DDPG's
    /// `dQ/da`).
    #[allow(clippy::too_many_arguments)]
    pub fn backward<T: Real>(
        &self,
        params: &[T],
        obs: ObsRef<'_, T>,
        actions: Option<&[T]>,
        ws: &mut Workspace<T>,
        d_out: &[T],
        grads: &mut [T],
        d_actions: Option<&mut [T]>,
    ) -> Result<(), NnError> {
        self.check_inputs(&obs, actions)?;
        let b = obs.agents();
        if ws.forward_agents != Some(b) || ws.pt.len() != self.table.len {
            return Err(NnError::Config(
                "backward needs a forward pass of this net on the same batch first".into(),
            ));
        }
        self.check_grads(params, b, d_out.len(), grads)?;
        let (stride, ai, od) = (self.cl.stride, self.act_in, self.out_dim);
        let plen = self.table.len;
        let pt = &ws.pt;
        let ent = (&ws.nbr_t[..], &ws.poi_t[..]);
        let actions = actions.unwrap_or(&[]);
        ws.cache
            .par_chunks_mut(CHUNK * stride)
            .zip(ws.scratch.par_chunks_mut(self.scratch_len))
            .zip(ws.chunk_grads.par_chunks_mut(plen))
            .zip(
                ws.d_act
                    .par_chunks_mut(if ai == 0 { 1 } else { CHUNK * ai }),
            )
            .zip(d_out.par_chunks(CHUNK * od))
            .enumerate()
            .for_each(|(ci, ((((cache, scratch), gt), dact), d_out))| {
                let job = BwdChunk {
                    net: self,
                    p: params,
                    pt,
                    obs: &obs,
                    actions,
                    ent,
                    d_out,
                    first: ci * CHUNK,
                };
                dispatch_bwd(&job, cache, scratch, gt, dact);
            });
        self.reduce_grads(ws, b, grads, d_actions)
    }

    fn check_grads<T>(
        &self,
        params: &[T],
        b: usize,
        d_out: usize,
        grads: &[T],
    ) -> Result<(), NnError> {
        for (name, expected, got) in [
            ("params", self.table.len, params.len()),
            ("grads", self.table.len, grads.len()),
            ("d_out", b * self.out_dim, d_out),
        ] {
            if expected != got {
                return Err(NnError::Shape {
                    name,
                    expected,
                    got,
                });
            }
        }
        Ok(())
    }

    /// The chunks' parameter gradients summed in chunk order (parallel over parameters only)
    /// into `grads`, and `d_actions` copied out.
    fn reduce_grads<T: Real>(
        &self,
        ws: &mut Workspace<T>,
        b: usize,
        grads: &mut [T],
        d_actions: Option<&mut [T]>,
    ) -> Result<(), NnError> {
        let (plen, ai) = (self.table.len, self.act_in);
        let nchunks = b.div_ceil(CHUNK);
        let cg = &ws.chunk_grads;
        ws.gt
            .par_chunks_mut(1024)
            .enumerate()
            .for_each(|(bi, out)| {
                let base = bi * 1024;
                out.fill(T::ZERO);
                for c in 0..nchunks {
                    let src = &cg[c * plen + base..c * plen + base + out.len()];
                    for (o, &s) in out.iter_mut().zip(src) {
                        *o += s;
                    }
                }
            });
        self.table.untranspose_into(&ws.gt, grads);
        if let Some(da) = d_actions {
            if da.len() != b * ai {
                return Err(NnError::Shape {
                    name: "d_actions",
                    expected: b * ai,
                    got: da.len(),
                });
            }
            da.copy_from_slice(&ws.d_act[..b * ai]);
        }
        Ok(())
    }

    /// Forward, loss gradient and backward in one sweep over the chunks of agents: each chunk's
    /// activations are still in the core's cache when its backward pass reads them. `loss(first,
    /// out, d_out, side)` is called once per chunk with the chunk's outputs `[nb, out_dim]` (agents
    /// `first..first + nb`) and must write `d_out = dL/d out` of those agents and their `side`
    /// values (`side_per` a agent: per-agent statistics such as a loss term). The result equals
    /// [`Net::forward`], the same `loss` over the whole batch, then [`Net::backward`], bit for bit:
    /// the chunks, their passes and the reduction order are the same. Writes `grads` (overwritten)
    /// and returns the outputs `[B, out_dim]`; no action input (a Q critic's `dQ/da` needs
    /// [`Net::backward`]).
    #[allow(clippy::too_many_arguments)]
    pub fn forward_backward<'w, T: Real, L>(
        &self,
        params: &[T],
        obs: ObsRef<'_, T>,
        ws: &'w mut Workspace<T>,
        side: (&mut [T], usize),
        loss: L,
        grads: &mut [T],
    ) -> Result<&'w [T], NnError>
    where
        L: Fn(usize, &[T], &mut [T], &mut [T]) + Sync,
    {
        self.prepare(params, &obs, None, ws)?;
        let b = obs.agents();
        let (stride, ai, od) = (self.cl.stride, self.act_in, self.out_dim);
        self.check_grads(params, b, b * od, grads)?;
        let (side, per) = side;
        if per == 0 || side.len() != b * per {
            return Err(NnError::Shape {
                name: "side",
                expected: b * per.max(1),
                got: side.len(),
            });
        }
        if ws.d_out.len() != b * od {
            ws.d_out.clear();
            ws.d_out.resize(b * od, T::ZERO);
        }
        let plen = self.table.len;
        let (pt, cl) = (&ws.pt, self.cl);
        let ent = (&ws.nbr_t[..], &ws.poi_t[..]);
        ws.cache
            .par_chunks_mut(CHUNK * stride)
            .zip(ws.scratch.par_chunks_mut(self.scratch_len))
            .zip(ws.chunk_grads.par_chunks_mut(plen))
            .zip(
                ws.d_act
                    .par_chunks_mut(if ai == 0 { 1 } else { CHUNK * ai }),
            )
            .zip(ws.out.par_chunks_mut(CHUNK * od))
            .zip(ws.d_out.par_chunks_mut(CHUNK * od))
            .zip(side.par_chunks_mut(CHUNK * per))
            .enumerate()
            .for_each(
                |(ci, ((((((cache, scratch), gt), dact), out), d_out), side))| {
                    let first = ci * CHUNK;
                    let fwd = FwdChunk {
                        net: self,
                        p: params,
                        pt,
                        obs: &obs,
                        actions: &[],
                        ent,
                        first,
                    };
                    dispatch_fwd(&fwd, cache, scratch);
                    for (r, o) in out.chunks_mut(od).enumerate() {
                        let at = r * stride + cl.out;
                        o.copy_from_slice(&cache[at..at + od]);
                    }
                    loss(first, out, d_out, side);
                    let bwd = BwdChunk {
                        net: self,
                        p: params,
                        pt,
                        obs: &obs,
                        actions: &[],
                        ent,
                        d_out,
                        first,
                    };
                    dispatch_bwd(&bwd, cache, scratch, gt, dact);
                },
            );
        ws.forward_agents = Some(b);
        self.reduce_grads(ws, b, grads, None)?;
        Ok(&ws.out)
    }

    /// The attention weights of agent `b` from the last forward pass (Fig. 10 attention map);
    /// `None` for the `mlp` encoder or an agent outside the batch.
    pub fn attention_map<T: Real>(&self, ws: &Workspace<T>, b: usize) -> Option<AttentionMap<T>> {
        if self.cfg.arch != Arch::Transformer || ws.forward_agents.is_none_or(|n| b >= n) {
            return None;
        }
        let c = &ws.cache[b * self.cl.stride..(b + 1) * self.cl.stride];
        Some(AttentionMap {
            heads: self.cfg.heads,
            uav: c[self.cl.u_alpha..self.cl.p_ebar].to_vec(),
            poi: c[self.cl.p_alpha..self.cl.h1pre].to_vec(),
        })
    }
}

/// Attention weights of one agent: `uav` is `[heads, M]`, `poi` `[heads, K]`, in slot order;
/// masked slots are exactly 0, each head's valid weights sum to 1 (all 0 with none valid).
#[derive(Debug, Clone, PartialEq)]
pub struct AttentionMap<T> {
    pub heads: usize,
    pub uav: Vec<T>,
    pub poi: Vec<T>,
}

/// Every buffer of a forward/backward pass, sized on first use for a batch size and reused
/// (no allocation per call while the batch size stays the same).
#[derive(Debug, Clone, Default)]
pub struct Workspace<T> {
    agents: usize,
    plen: usize,
    forward_agents: Option<usize>,
    /// Parameters with every weight transposed to `[in, out]`.
    pt: Vec<T>,
    cache: Vec<T>,
    out: Vec<T>,
    scratch: Vec<T>,
    chunk_grads: Vec<T>,
    gt: Vec<T>,
    d_act: Vec<T>,
    /// `dL/d out` of [`Net::forward_backward`]'s chunks.
    d_out: Vec<T>,
    /// Neighbour tokens `[B, D, M]` and PoIs `[E, 4, K]` of the last forward pass, feature-major.
    nbr_t: Vec<T>,
    poi_t: Vec<T>,
}

impl<T: Real> Workspace<T> {
    pub fn new() -> Self {
        Self {
            agents: 0,
            plen: 0,
            forward_agents: None,
            pt: Vec::new(),
            cache: Vec::new(),
            out: Vec::new(),
            scratch: Vec::new(),
            chunk_grads: Vec::new(),
            gt: Vec::new(),
            d_act: Vec::new(),
            d_out: Vec::new(),
            nbr_t: Vec::new(),
            poi_t: Vec::new(),
        }
    }

    /// Outputs of the last forward pass.
    pub fn outputs(&self) -> &[T] {
        &self.out
    }

    fn ensure(&mut self, net: &Net, agents: usize, obs: &ObsRef<'_, T>) {
        let plen = net.table.len;
        let nchunks = agents.div_ceil(CHUNK);
        let want = [
            (&mut self.pt, plen),
            (&mut self.cache, agents * net.cl.stride),
            (&mut self.out, agents * net.out_dim),
            (&mut self.scratch, nchunks * net.scratch_len),
            (&mut self.chunk_grads, nchunks * plen),
            (&mut self.gt, plen),
            // With no action input, one dummy value per chunk keeps the chunk zip aligned.
            (
                &mut self.d_act,
                if net.act_in == 0 {
                    nchunks
                } else {
                    agents * net.act_in
                },
            ),
            (&mut self.nbr_t, obs.nbr_feat.len()),
            (&mut self.poi_t, obs.poi_feat.len()),
        ];
        for (v, n) in want {
            if v.len() != n {
                v.clear();
                v.resize(n, T::ZERO);
            }
        }
        self.agents = agents;
        self.plen = plen;
        self.forward_agents = None;
    }
}

/// One chunk of a forward pass: the agents `first..first + CHUNK` (or fewer at the end).
struct FwdChunk<'a, 'o, T> {
    net: &'a Net,
    p: &'a [T],
    pt: &'a [T],
    obs: &'a ObsRef<'o, T>,
    actions: &'a [T],
    ent: (&'a [T], &'a [T]),
    first: usize,
}

struct BwdChunk<'a, 'o, T> {
    net: &'a Net,
    p: &'a [T],
    pt: &'a [T],
    obs: &'a ObsRef<'o, T>,
    actions: &'a [T],
    ent: (&'a [T], &'a [T]),
    /// `dL/d out` of this chunk's agents (`[nb, out_dim]`).
    d_out: &'a [T],
    first: usize,
}

#[inline(always)]
fn fwd_chunk<T: Real>(j: &FwdChunk<'_, '_, T>, cache: &mut [T], scratch: &mut [T]) {
    j.net.chunk_forward(j, cache, scratch)
}

#[inline(always)]
fn bwd_chunk<T: Real>(
    j: &BwdChunk<'_, '_, T>,
    cache: &mut [T],
    scratch: &mut [T],
    gt: &mut [T],
    dact: &mut [T],
) {
    j.net.chunk_backward(j, cache, scratch, gt, dact)
}

/// A chunk's scratch, split into its batch matrices (`CHUNK` rows each).
struct ChunkScratch<'s, T> {
    /// Head input `[relu(z), a]` and its gradient, `z_dim + act_in` a row.
    x: &'s mut [T],
    dx: &'s mut [T],
    /// `relu(h1)` and its gradient.
    h1: &'s mut [T],
    dh1: &'s mut [T],
    /// Gradient of the head's pre-activation output.
    dpre: &'s mut [T],
    /// Attention head outputs `o` (forward), their gradient (backward); `d att`; `d q`.
    o: &'s mut [T],
    datt: &'s mut [T],
    dq: &'s mut [T],
    /// 1 / 0: the agent saw an entity of the type (forward).
    valid: &'s mut [T],
    /// One agent's softmax-backward scores and flat observation.
    ds: &'s mut [T],
    flat: &'s mut [T],
}

impl<'s, T> ChunkScratch<'s, T> {
    fn split(net: &Net, s: &'s mut [T]) -> Self {
        let (zx, hid, od, d) = (
            net.z_dim + net.act_in,
            net.cfg.hidden,
            net.out_dim,
            net.cfg.d_model,
        );
        let (x, s) = s.split_at_mut(CHUNK * zx);
        let (dx, s) = s.split_at_mut(CHUNK * zx);
        let (h1, s) = s.split_at_mut(CHUNK * hid);
        let (dh1, s) = s.split_at_mut(CHUNK * hid);
        let (dpre, s) = s.split_at_mut(CHUNK * od);
        let (o, s) = s.split_at_mut(CHUNK * d);
        let (datt, s) = s.split_at_mut(CHUNK * d);
        let (dq, s) = s.split_at_mut(CHUNK * d);
        let (valid, s) = s.split_at_mut(CHUNK * d);
        let (ds, flat) = s.split_at_mut(net.cfg.nbr_slots().max(net.cfg.pois));
        ChunkScratch {
            x,
            dx,
            h1,
            dh1,
            dpre,
            o,
            datt,
            dq,
            valid,
            ds,
            flat,
        }
    }
}

// The same loops compiled for AVX2 and picked at run time. No FMA is enabled and Rust never
// contracts `a * b + c`, so both versions round identically: results do not depend on the CPU.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn fwd_chunk_avx2<T: Real>(j: &FwdChunk<'_, '_, T>, c: &mut [T], s: &mut [T]) {
    fwd_chunk(j, c, s)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn bwd_chunk_avx2<T: Real>(
    j: &BwdChunk<'_, '_, T>,
    c: &mut [T],
    s: &mut [T],
    g: &mut [T],
    d: &mut [T],
) {
    bwd_chunk(j, c, s, g, d)
}

fn dispatch_fwd<T: Real>(j: &FwdChunk<'_, '_, T>, c: &mut [T], s: &mut [T]) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU supports AVX2 (checked just above).
        return unsafe { fwd_chunk_avx2(j, c, s) };
    }
    fwd_chunk(j, c, s)
}

fn dispatch_bwd<T: Real>(
    j: &BwdChunk<'_, '_, T>,
    c: &mut [T],
    s: &mut [T],
    g: &mut [T],
    d: &mut [T],
) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU supports AVX2 (checked just above).
        return unsafe { bwd_chunk_avx2(j, c, s, g, d) };
    }
    bwd_chunk(j, c, s, g, d)
}
