// env_bindings.wgsl — the state bindings shared by the step shaders (prepended after
// env_common.wgsl; twin: gpu::env::ENV_BINDINGS). One layout for all step kernels, so one
// bind-group shape serves the whole slot.

@group(0) @binding(0) var<uniform> P: Params;
// ctrl[CTRL_T] = slots played (t), ctrl[CTRL_ERROR] = error flag (env_common.wgsl).
@group(0) @binding(1) var<storage, read_write> ctrl: array<u32>;
// [E, N, 2] network actions in [-1, 1].
@group(0) @binding(2) var<storage, read_write> actions: array<f32>;
@group(0) @binding(3) var<storage, read_write> uav_f: array<f32>;
@group(0) @binding(4) var<storage, read_write> uav_u: array<u32>;
// [E, K] of vec2: (x, y) of each PoI, and (n_tk, coverage count): components PF_* and PU_*.
@group(0) @binding(5) var<storage, read> poi_f: array<vec2<f32>>;
@group(0) @binding(6) var<storage, read_write> poi_u: array<vec2<u32>>;
// [E, K, words]: bit i of word i/32 = link (k, i) active in the last slot.
@group(0) @binding(7) var<storage, read_write> act_bits: array<u32>;
@group(0) @binding(8) var<storage, read_write> env_f: array<f32>;
@group(0) @binding(9) var<storage, read_write> env_u: array<u32>;
// [E, K, N] link delays, written only by a poi_links specialised with DEBUG_LINKS = 1 (tests);
// -1 = not in range.
@group(0) @binding(10) var<storage, read_write> dbg: array<f32>;
// [E, N] (x, y) of each UAV that is alive, FAR otherwise: one load instead of three (x, y and a
// liveness plane) in the per-PoI loops. move_uavs writes it with the slot's start-of-slot
// liveness (what poi_links needs), uav_energy with the liveness after the slot's bill (what the
// next observations need).
@group(0) @binding(11) var<storage, read_write> uav_live: array<vec2<f32>>;

fn uf(plane: u32, i: u32) -> u32 { return plane * P.envs * P.n + i; }
fn ef(plane: u32, e: u32) -> u32 { return plane * P.envs + e; }
