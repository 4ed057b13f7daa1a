//! Every shader parses and validates with naga, its bindings match the Rust declaration, every
//! `shaders/*.wgsl` file is used, and the Rust twins of the WGSL constants agree. No GPU needed.

use acp_gpu::gpu::kernel::{reflect, specialise};
use acp_gpu::gpu::{all_shaders, Access, Binding, Shader};

/// `shader` with its `// @specialise` constants set to `n` (what the wrappers do with the batch's
/// N); unchanged when it has none.
fn specialised(s: &Shader, n: u32) -> String {
    let names: Vec<&str> = s
        .source
        .lines()
        .filter_map(|l| l.strip_suffix("// @specialise"))
        .filter_map(|d| d.trim().strip_prefix("const ")?.split(':').next())
        .collect();
    let consts: Vec<(&str, u32)> = names.iter().map(|&c| (c, n)).collect();
    specialise(s, &consts).unwrap_or_else(|e| panic!("{e}"))
}

#[test]
fn every_shader_validates_and_matches_its_declared_bindings() {
    for s in all_shaders() {
        let src = specialised(s, 6);
        let s = &Shader {
            stem: s.stem,
            source: &src,
            bindings: s.bindings,
        };
        let r = reflect(s).unwrap_or_else(|e| panic!("{e}"));
        assert!(
            !r.entry_points.is_empty(),
            "{}: no compute entry point",
            s.stem
        );
        for (name, wg) in &r.entry_points {
            // Shaders index with `gid.x + gid.y * nwg.x * WG`, WG = 64 (env_common.wgsl).
            assert_eq!(*wg, [64, 1, 1], "{}::{name} workgroup size", s.stem);
        }
    }
}

#[test]
fn an_unspecialised_shader_is_refused_with_the_constant_named() {
    use acp_gpu::gpu::{poi_links, uav_energy};
    for s in [&poi_links::SHADER, &uav_energy::SHADER] {
        let e = specialise(s, &[]).expect_err("MAXN left at its placeholder must fail");
        assert!(e.to_string().contains("`MAXN` must be specialised"), "{e}");
        // The placeholder itself does not validate either (a zero-length array), so no other
        // route can run it.
        let raw = reflect(s).expect_err("MAXN = 0 must not validate");
        assert!(!raw.to_string().is_empty());
        let rest: &[(&str, u32)] = if s.stem == "poi_links" {
            &[("DEBUG_LINKS", 0)]
        } else {
            &[]
        };
        let all: Vec<(&str, u32)> = [("MAXN", 6)].iter().chain(rest).copied().collect();
        assert!(specialise(s, &all).is_ok());
        // Every placeholder must be set: MAXN alone leaves poi_links' DEBUG_LINKS unset.
        if !rest.is_empty() {
            let e = specialise(s, &[("MAXN", 6)]).expect_err("DEBUG_LINKS unset must fail");
            assert!(
                e.to_string().contains("`DEBUG_LINKS` must be specialised"),
                "{e}"
            );
        }
    }
}

#[test]
fn a_binding_mismatch_is_caught() {
    let s = all_shaders()[0];
    assert_eq!(
        s.stem, "move_uavs",
        "a shader without specialisation constants"
    );
    let mut decl: Vec<Binding> = s.bindings.to_vec();
    decl[3].access = Access::Read;
    let bad = Shader {
        stem: "mismatch",
        source: s.source,
        bindings: Box::leak(decl.into_boxed_slice()),
    };
    let e = reflect(&bad)
        .expect_err("a wrong access must fail")
        .to_string();
    assert!(e.contains(s.bindings[3].name), "{e}");
    let short = Shader {
        stem: "short",
        source: s.source,
        bindings: &s.bindings[..2],
    };
    assert!(reflect(&short).is_err());
}

/// Every `shaders/*.wgsl` file with its text.
fn wgsl_files() -> Vec<(std::path::PathBuf, String)> {
    let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/shaders");
    let mut v = Vec::new();
    for f in std::fs::read_dir(dir).unwrap() {
        let p = f.unwrap().path();
        if p.extension().and_then(|e| e.to_str()) == Some("wgsl") {
            let text = std::fs::read_to_string(&p).unwrap();
            v.push((p, text));
        }
    }
    v
}

#[test]
fn every_wgsl_file_is_part_of_a_shader() {
    let mut files = 0;
    for (p, text) in wgsl_files() {
        files += 1;
        let stem = p.file_stem().unwrap().to_str().unwrap();
        let used = all_shaders().iter().any(|s| s.source.contains(&text));
        assert!(used, "shaders/{stem}.wgsl is not embedded by any Shader");
        if !matches!(stem, "env_common" | "env_bindings" | "reduce") {
            assert!(
                all_shaders().iter().any(|s| s.stem == stem),
                "shaders/{stem}.wgsl has no wrapper with the same stem"
            );
            let wrapper = format!("{}/src/gpu/{stem}.rs", env!("CARGO_MANIFEST_DIR"));
            assert!(std::path::Path::new(&wrapper).exists(), "missing {wrapper}");
        }
    }
    assert!(files >= 8, "found only {files} shader files");
}

#[test]
fn plane_indices_come_from_the_wgsl_and_are_distinct_within_each_buffer() {
    use acp_gpu::gpu::env::plane::*;
    // The Rust constants are read from env_common.wgsl at compile time; check they are a
    // permutation of 0..PLANES per buffer (a duplicated index would alias two planes).
    for (planes, idx) in [
        (
            UF_PLANES,
            vec![
                UF_X, UF_Y, UF_ENERGY, UF_V, UF_OMEGA, UF_SHARE, UF_REWARD, UF_USED,
            ],
        ),
        (
            UU_PLANES,
            vec![UU_CHI, UU_LOST, UU_DEPLETED, UU_LOAD, UU_NBRS, UU_ALIVE],
        ),
        (PF_PLANES, vec![PF_X, PF_Y]),
        (PU_PLANES, vec![PU_NTK, PU_COV]),
        (EF_PLANES, vec![EF_FAIR, EF_RET]),
        (EU_PLANES, vec![EU_OOB, EU_LOST, EU_DEPLETED]),
    ] {
        let mut v = idx.clone();
        v.sort();
        assert_eq!(v, (0..planes).collect::<Vec<_>>(), "{idx:?}");
    }
    assert_ne!(CTRL_T, CTRL_ERROR);
    assert_eq!(
        acp_gpu::gpu::kernel::wgsl_u32("const A_B: u32 = 17u;\nconst A: u32 = 3u;", "A"),
        3
    );
    let common = include_str!("../shaders/env_common.wgsl");
    assert!(
        common.contains("const FAR: f32 = 3.0e38;"),
        "FAR twin in gpu::env"
    );
}

/// The uniform struct's fields as naga sees them in `src`, checked against `GpuParams`.
fn params_check(src: &str) -> Result<bool, String> {
    use acp_gpu::gpu::env::GpuParams;
    let module = naga::front::wgsl::parse_str(src).map_err(|e| e.to_string())?;
    acp_gpu::gpu::kernel::check_uniform_layout(
        &module,
        "Params",
        GpuParams::LAYOUT,
        std::mem::size_of::<GpuParams>(),
    )
}

#[test]
fn the_params_layout_check_sees_names_offsets_and_types() {
    let src = include_str!("../shaders/env_common.wgsl");
    assert_eq!(params_check(src), Ok(true), "the shipped struct matches");
    // Two f32 fields swapped: same count and size, which a field count cannot see.
    let swapped = src.replacen("side: f32, dt_fly: f32,", "dt_fly: f32, side: f32,", 1);
    assert_ne!(swapped, src, "the test must edit the struct");
    let e = params_check(&swapped).expect_err("swapped fields must fail");
    assert!(e.contains("side") && e.contains("dt_fly"), "{e}");
    // A u32 field retyped as f32 at the same offset.
    let retyped = src.replacen("slots: u32,", "slots: f32,", 1);
    assert_ne!(retyped, src);
    let e = params_check(&retyped).expect_err("a retyped field must fail");
    assert!(e.contains("slots"), "{e}");
    // A field dropped.
    let dropped = src.replacen(" pad0: f32,", "", 1);
    assert_ne!(dropped, src);
    assert!(params_check(&dropped).is_err());
    // The check runs whenever a kernel's shader is reflected (so at pipeline build): a shader
    // with the swapped struct is refused.
    let s = all_shaders()[0];
    let bad_src = s
        .source
        .replacen("side: f32, dt_fly: f32,", "dt_fly: f32, side: f32,", 1);
    let bad = Shader {
        stem: s.stem,
        source: &bad_src,
        bindings: s.bindings,
    };
    let e = reflect(&bad).expect_err("reflect must run the layout check");
    assert!(e.to_string().contains("dt_fly"), "{e}");
}

#[test]
fn specialised_poi_links_validate_for_every_supported_n() {
    use acp_gpu::gpu::{poi_links, uav_energy};
    for n in [1u32, 2, 13, 32, 33, 64] {
        let u = specialise(&uav_energy::SHADER, &[("MAXN", n)]).unwrap();
        reflect(&Shader {
            stem: "uav_energy",
            source: &u,
            bindings: uav_energy::SHADER.bindings,
        })
        .unwrap_or_else(|e| panic!("uav_energy N = {n}: {e}"));
        let debug = u32::from(n % 2 == 1);
        let src = specialise(&poi_links::SHADER, &[("MAXN", n), ("DEBUG_LINKS", debug)]).unwrap();
        assert!(src.contains(&format!("const MAXN: u32 = {n}u;")));
        assert!(src.contains(&format!("const DEBUG_LINKS: u32 = {debug}u;")));
        let s = Shader {
            stem: "poi_links",
            source: &src,
            bindings: poi_links::SHADER.bindings,
        };
        reflect(&s).unwrap_or_else(|e| panic!("N = {n}: {e}"));
    }
    assert!(specialise(&poi_links::SHADER, &[("NOPE", 1)]).is_err());
}

/// Pipelines are built without naga's loop bounding (`gpu::kernel::runtime_checks`), which is
/// sound only if no shader can loop forever. Every loop must be a `for` over a counter that
/// counts up to a bound (`i++`, `i += STEP`, `i = i + STEP`, STEP a constant or a thread count,
/// never 0) or halves down to 0; no `loop` or `while`.
#[test]
fn every_shader_loop_is_a_bounded_for_loop() {
    let mut fors = 0;
    for (p, text) in wgsl_files() {
        for (no, line) in text.lines().enumerate() {
            let code = line.split("//").next().unwrap();
            let at = format!("{}:{}: {}", p.display(), no + 1, line.trim());
            let words: Vec<&str> = code
                .split(|c: char| !(c.is_alphanumeric() || c == '_'))
                .collect();
            assert!(
                !words.iter().any(|w| *w == "loop" || *w == "while"),
                "{at}: only bounded for loops are allowed"
            );
            let Some(i) = code.find("for (") else {
                continue;
            };
            fors += 1;
            let head = &code[i + 5..code.rfind(')').unwrap()];
            let parts: Vec<&str> = head.split(';').map(str::trim).collect();
            assert_eq!(parts.len(), 3, "{at}");
            let var = parts[0]
                .strip_prefix("var ")
                .and_then(|s| s.split('=').next())
                .map(str::trim)
                .unwrap_or_else(|| panic!("{at}: the loop declares its counter"));
            let up = parts[1].starts_with(&format!("{var} < "));
            let step = parts[2]
                .strip_prefix(&format!("{var} += "))
                .or_else(|| parts[2].strip_prefix(&format!("{var} = {var} + ")));
            let up_ok =
                parts[2] == format!("{var}++") || step.is_some_and(|s| s != "0u" && s != "0");
            let down = parts[1] == format!("{var} > 0u")
                && (parts[2] == format!("{var} /= 2u")
                    || parts[2] == format!("{var} = {var} / 2u"));
            assert!((up && up_ok) || down, "{at}: not a counted loop");
        }
    }
    assert!(fors > 50, "found only {fors} for loops");
}
