//! safetensors checkpoints: every parameter tensor under its `docs/MODEL.md` name (f32,
//! little-endian, PyTorch `[out, in]` weights) and a metadata header (`__metadata__`, strings
//! only, as the format requires) with the architecture, observation layout, network config,
//! config hash and step.
//!
//! Writes are atomic (temporary file in the same directory, fsync, rename), so a crash never
//! leaves a half-written checkpoint under the final name. Every file carries the SHA-256 of its
//! data section (every tensor's bytes, as stored after the header) in the metadata key
//! [`DATA_SHA256_KEY`] (a string, as the format requires: PyTorch and the `safetensors` package
//! load the file as before). Loading checks it first, then names, shapes, dtypes and finiteness,
//! and reports the first problem as a [`CheckpointError`]; it never panics on a bad file. A
//! file without the key (written before acp-gpu 0.1's issue 39, or with its header damaged) is
//! refused: docs/RELIABILITY.md says how to add it to a file one trusts.

use super::{Net, NetConfig};
use safetensors::tensor::{Dtype, SafeTensors, TensorView};
use std::collections::{BTreeMap, HashMap};
use std::io::Write;
use std::path::Path;

/// The metadata key holding the SHA-256 (64 lowercase hex digits) of the data section.
pub const DATA_SHA256_KEY: &str = "data_sha256";

/// Value of the `format` metadata key.
pub const FORMAT: &str = "acp-gpu/nn/1";

/// Errors reading or writing a tensor file; each names the file.
#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    #[error("{path}: cannot read: {reason}")]
    Read { path: String, reason: String },
    #[error("{path}: cannot write: {reason}")]
    Write { path: String, reason: String },
    #[error("{path}: not a valid safetensors file (truncated or corrupted?): {reason}")]
    Format { path: String, reason: String },
    #[error("{path}: metadata: {reason}")]
    Meta { path: String, reason: String },
    #[error("{path}: missing tensor `{name}`")]
    Missing { path: String, name: String },
    #[error("{path}: unexpected tensor `{name}` (not part of this network)")]
    Unexpected { path: String, name: String },
    #[error("{path}: tensor `{name}` has shape {got:?}, expected {expected:?}")]
    Shape {
        path: String,
        name: String,
        expected: Vec<usize>,
        got: Vec<usize>,
    },
    #[error("{path}: tensor `{name}` has dtype {got}, expected F32")]
    Dtype {
        path: String,
        name: String,
        got: String,
    },
    #[error("{path}: {reason}")]
    Checksum { path: String, reason: String },
    #[error("{path}: tensor `{name}` holds a non-finite value at index {index}")]
    NonFinite {
        path: String,
        name: String,
        index: usize,
    },
}

/// The metadata header of a checkpoint.
#[derive(Debug, Clone, PartialEq)]
pub struct CheckpointMeta {
    /// Network sizes and architecture (rebuilds the [`Net`]s).
    pub net: NetConfig,
    /// Hash of the resolved run config ([`config_hash`]), to spot a checkpoint used with another
    /// environment.
    pub config_hash: String,
    /// Training step (gradient updates) at save time.
    pub step: u64,
    /// The connectivity safety layer the actor was trained with (`policy::safety`): its margin
    /// in slots' moves, metadata key `safety_margin_slots`; absent = none (every older file).
    pub safety_margin_slots: Option<f32>,
}

impl CheckpointMeta {
    pub fn to_map(&self) -> HashMap<String, String> {
        let m = self.net.nbr_slots();
        let k = self.net.pois;
        let layout = format!(
            "self_feat[5]=(e/E_max,x/L,y/L,chi,t/T); nbr_feat[{m},5]+nbr_mask[{m}]; \
             poi_feat[{k},4]=(x/L,y/L,c_k,n_k/N)+poi_mask[{k}]; see docs/MODEL.md"
        );
        let mut map = HashMap::from([
            ("format".to_string(), FORMAT.to_string()),
            ("arch".to_string(), self.net.arch.name().to_string()),
            ("obs_layout".to_string(), layout),
            (
                "net_config".to_string(),
                serde_json::to_string(&self.net).unwrap_or_default(),
            ),
            ("config_hash".to_string(), self.config_hash.clone()),
            ("step".to_string(), self.step.to_string()),
        ]);
        if let Some(m) = self.safety_margin_slots {
            map.insert(SAFETY_KEY.to_string(), m.to_string());
        }
        map
    }

    pub fn from_map(path: &str, m: &HashMap<String, String>) -> Result<Self, CheckpointError> {
        let meta = |reason: String| CheckpointError::Meta {
            path: path.to_string(),
            reason,
        };
        let get = |k: &str| m.get(k).ok_or_else(|| meta(format!("missing key `{k}`")));
        let fmt = get("format")?;
        if fmt != FORMAT {
            return Err(meta(format!("format `{fmt}`, expected `{FORMAT}`")));
        }
        let net: NetConfig = serde_json::from_str(get("net_config")?)
            .map_err(|e| meta(format!("net_config: {e}")))?;
        let step = get("step")?
            .parse()
            .map_err(|e| meta(format!("step: {e}")))?;
        let safety_margin_slots = match m.get(SAFETY_KEY) {
            None => None,
            Some(v) => match v.parse::<f32>() {
                Ok(x) if (0.0..=4.0).contains(&x) => Some(x),
                _ => {
                    return Err(meta(format!(
                        "{SAFETY_KEY}: `{v}` is not a margin in [0, 4]"
                    )))
                }
            },
        };
        Ok(Self {
            net,
            config_hash: get("config_hash")?.clone(),
            step,
            safety_margin_slots,
        })
    }
}

/// Metadata key of [`CheckpointMeta::safety_margin_slots`].
pub const SAFETY_KEY: &str = "safety_margin_slots";

/// FNV-1a 64-bit hash of a resolved config text, as 16 hex digits.
pub fn config_hash(text: &str) -> String {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in text.bytes() {
        h ^= b as u64;
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    format!("{h:016x}")
}

fn to_bytes(v: &[f32]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

/// Writes named f32 tensors (`name`, `shape`, values) and string metadata atomically.
pub fn write_tensors(
    path: &Path,
    tensors: &[(String, Vec<usize>, &[f32])],
    metadata: Option<HashMap<String, String>>,
) -> Result<(), CheckpointError> {
    let ps = path.display().to_string();
    let werr = |reason: String| CheckpointError::Write {
        path: ps.clone(),
        reason,
    };
    let bytes: Vec<Vec<u8>> = tensors.iter().map(|(_, _, v)| to_bytes(v)).collect();
    let mut views = Vec::with_capacity(tensors.len());
    for ((name, shape, _), b) in tensors.iter().zip(&bytes) {
        let view = TensorView::new(Dtype::F32, shape.clone(), b)
            .map_err(|e| werr(format!("tensor `{name}`: {e}")))?;
        views.push((name.clone(), view));
    }
    // The data section does not depend on the metadata: serialise, digest it, then serialise
    // again with the digest in the metadata.
    let mut metadata = metadata.unwrap_or_default();
    metadata.remove(DATA_SHA256_KEY);
    let first = safetensors::serialize(views.clone(), Some(metadata.clone()))
        .map_err(|e| werr(e.to_string()))?;
    let (_, section) =
        split_data(&first).ok_or_else(|| werr("serialised header is malformed".into()))?;
    metadata.insert(DATA_SHA256_KEY.into(), crate::sha256::sha256_hex(section));
    let data = safetensors::serialize(views, Some(metadata)).map_err(|e| werr(e.to_string()))?;
    let data = canonical_header(data).map_err(werr)?;
    let file_name = path
        .file_name()
        .ok_or_else(|| werr("not a file path".into()))?
        .to_string_lossy()
        .to_string();
    let tmp = path.with_file_name(format!(".{file_name}.tmp{}", std::process::id()));
    let write = || -> std::io::Result<()> {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(&data)?;
        f.sync_all()?;
        std::fs::rename(&tmp, path)
    };
    write().map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        werr(e.to_string())
    })
}

/// The header length and the data section of a serialised safetensors file, or `None` when its
/// header length runs past its end.
fn split_data(file: &[u8]) -> Option<(u64, &[u8])> {
    let n = u64::from_le_bytes(file.get(..8)?.try_into().ok()?);
    let start = usize::try_from(n).ok()?.checked_add(8)?;
    Some((n, file.get(start..)?))
}

/// `data` (a serialised safetensors file) with its JSON header's keys in sorted order, so the
/// same tensors and metadata give the same bytes in every process (the crate writes
/// `__metadata__` in its `HashMap`'s order, which is seeded per process). The tensors' offsets are
/// relative to the data section, so the key order does not change what the file holds; the
/// header is padded with spaces to a multiple of 8 bytes, as the crate pads it.
fn canonical_header(data: Vec<u8>) -> Result<Vec<u8>, String> {
    let bad = || "serialised header is malformed".to_string();
    let n = u64::from_le_bytes(
        data.get(..8)
            .ok_or_else(bad)?
            .try_into()
            .map_err(|_| bad())?,
    );
    let end = usize::try_from(n)
        .ok()
        .and_then(|n| n.checked_add(8))
        .ok_or_else(bad)?;
    let header = data.get(8..end).ok_or_else(bad)?;
    // serde_json's `Map` is a `BTreeMap` here (no `preserve_order` feature): sorted keys.
    let value: serde_json::Value = serde_json::from_slice(header).map_err(|e| e.to_string())?;
    let mut sorted = serde_json::to_vec(&value).map_err(|e| e.to_string())?;
    while sorted.len() % 8 != 0 {
        sorted.push(b' ');
    }
    let mut out = Vec::with_capacity(8 + sorted.len() + data.len() - end);
    out.extend_from_slice(&(sorted.len() as u64).to_le_bytes());
    out.extend_from_slice(&sorted);
    out.extend_from_slice(&data[end..]);
    Ok(out)
}

/// The tensors of a file, checked: every one f32 with finite values. Returns
/// `name -> (shape, values)` and the string metadata.
pub type TensorMap = BTreeMap<String, (Vec<usize>, Vec<f32>)>;

/// Reads every tensor of a safetensors file (f32 only, finite values only).
pub fn read_tensors(path: &Path) -> Result<(TensorMap, HashMap<String, String>), CheckpointError> {
    let ps = path.display().to_string();
    let bytes = crate::bounded::read(path, crate::bounded::TENSOR_FILE_BYTES).map_err(|e| {
        CheckpointError::Read {
            path: ps.clone(),
            reason: e.to_string(),
        }
    })?;
    let format = |e: safetensors::SafeTensorError| CheckpointError::Format {
        path: ps.clone(),
        reason: e.to_string(),
    };
    let (_, header) = SafeTensors::read_metadata(&bytes).map_err(format)?;
    // The layout first (a truncated file is a format error), then the checksum of the data.
    let st = SafeTensors::deserialize(&bytes).map_err(format)?;
    let meta = header.metadata().clone().unwrap_or_default();
    let sum = |reason: String| CheckpointError::Checksum {
        path: ps.clone(),
        reason,
    };
    let want = meta.get(DATA_SHA256_KEY).ok_or_else(|| {
        sum(format!("no `{DATA_SHA256_KEY}` in its metadata: written by an older acp-gpu, or its header is damaged; docs/RELIABILITY.md says how to add it to a file you trust"))
    })?;
    let (_, section) =
        split_data(&bytes).ok_or_else(|| sum("header length past the end".into()))?;
    if crate::sha256::sha256_hex(section) != *want {
        return Err(sum(format!(
            "the tensor data do not match their checksum (`{DATA_SHA256_KEY}`): the file is corrupt or was edited"
        )));
    }
    let mut out = TensorMap::new();
    for (name, view) in st.tensors() {
        if view.dtype() != Dtype::F32 {
            return Err(CheckpointError::Dtype {
                path: ps,
                name,
                got: format!("{:?}", view.dtype()),
            });
        }
        let vals: Vec<f32> = view
            .data()
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect();
        if let Some(index) = vals.iter().position(|v| !v.is_finite()) {
            return Err(CheckpointError::NonFinite {
                path: ps,
                name,
                index,
            });
        }
        out.insert(name, (view.shape().to_vec(), vals));
    }
    Ok((out, meta))
}

/// Saves the parameters of one or more networks (distinct prefixes) with `meta`.
pub fn save_checkpoint(
    path: &Path,
    nets: &[(&Net, &[f32])],
    meta: &CheckpointMeta,
) -> Result<(), CheckpointError> {
    let mut tensors = Vec::new();
    for (net, params) in nets {
        if params.len() != net.table.len {
            return Err(CheckpointError::Write {
                path: path.display().to_string(),
                reason: format!(
                    "`{}` has {} parameters, expected {}",
                    net.prefix,
                    params.len(),
                    net.table.len
                ),
            });
        }
        for e in &net.table.entries {
            tensors.push((e.name.clone(), e.shape.clone(), &params[e.range()]));
        }
    }
    write_tensors(path, &tensors, Some(meta.to_map()))
}

/// Reads only the metadata header (to rebuild the networks before loading them).
pub fn read_meta(path: &Path) -> Result<CheckpointMeta, CheckpointError> {
    let (_, meta) = read_tensors(path)?;
    CheckpointMeta::from_map(&path.display().to_string(), &meta)
}

/// Loads the parameters of `nets` (one vector per net, in order). Tensors of other prefixes
/// (e.g. the critic when only the actor is wanted) are ignored; a missing tensor, an unknown
/// tensor under a requested prefix, a wrong shape, dtype or a non-finite value is an error.
pub fn load_checkpoint(
    path: &Path,
    nets: &[&Net],
) -> Result<(Vec<Vec<f32>>, CheckpointMeta), CheckpointError> {
    let ps = path.display().to_string();
    let (tensors, meta) = read_tensors(path)?;
    let meta = CheckpointMeta::from_map(&ps, &meta)?;
    for name in tensors.keys() {
        let mine = nets
            .iter()
            .any(|n| name.starts_with(&format!("{}.", n.prefix)));
        if mine && !nets.iter().any(|n| n.table.get(name).is_some()) {
            return Err(CheckpointError::Unexpected {
                path: ps,
                name: name.clone(),
            });
        }
    }
    let mut out = Vec::with_capacity(nets.len());
    for net in nets {
        let mut p = vec![0.0f32; net.table.len];
        for e in &net.table.entries {
            let (shape, vals) = tensors
                .get(&e.name)
                .ok_or_else(|| CheckpointError::Missing {
                    path: ps.clone(),
                    name: e.name.clone(),
                })?;
            if *shape != e.shape {
                return Err(CheckpointError::Shape {
                    path: ps,
                    name: e.name.clone(),
                    expected: e.shape.clone(),
                    got: shape.clone(),
                });
            }
            p[e.range()].copy_from_slice(vals);
        }
        out.push(p);
    }
    Ok((out, meta))
}

/// Loads the actor of a checkpoint, rebuilding it from the checkpoint's own `net_config`.
pub fn load_actor(path: &Path) -> Result<(Net, Vec<f32>, CheckpointMeta), CheckpointError> {
    let meta = read_meta(path)?;
    let net = Net::actor(&meta.net).map_err(|e| CheckpointError::Meta {
        path: path.display().to_string(),
        reason: e.to_string(),
    })?;
    let (mut p, meta) = load_checkpoint(path, &[&net])?;
    Ok((net, p.remove(0), meta))
}
