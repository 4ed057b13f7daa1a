//! Every shader parses and validates with naga, its bindings match the Rust declaration, every
//! `shaders/*.wgsl` file is used, and the Rust twins of the WGSL constants agree. No GPU needed.

use acp_gpu::gpu::{all_shaders, kernel::reflect, Access, Binding, Shader};

#[test]
fn every_shader_validates_and_matches_its_declared_bindings() {
    for s in all_shaders() {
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
fn a_binding_mismatch_is_caught() {
    let s = all_shaders()[0];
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

#[test]
fn every_wgsl_file_is_part_of_a_shader() {
    let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/shaders");
    let mut files = 0;
    for f in std::fs::read_dir(dir).unwrap() {
        let p = f.unwrap().path();
        if p.extension().and_then(|e| e.to_str()) != Some("wgsl") {
            continue;
        }
        files += 1;
        let text = std::fs::read_to_string(&p).unwrap();
        let stem = p.file_stem().unwrap().to_str().unwrap();
        let used = all_shaders().iter().any(|s| s.source.contains(&text));
        assert!(used, "shaders/{stem}.wgsl is not embedded by any Shader");
        if !matches!(stem, "env_common" | "env_bindings") {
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
fn wgsl_constants_match_their_rust_twins() {
    use acp_gpu::gpu::env::plane::*;
    let common = include_str!("../shaders/env_common.wgsl");
    let find = |name: &str| -> u32 {
        let pat = format!("const {name}: u32 = ");
        let at = common
            .find(&pat)
            .unwrap_or_else(|| panic!("{name} not in WGSL"))
            + pat.len();
        common[at..].split('u').next().unwrap().parse().unwrap()
    };
    for (name, v) in [
        ("UF_X", UF_X),
        ("UF_Y", UF_Y),
        ("UF_ENERGY", UF_ENERGY),
        ("UF_V", UF_V),
        ("UF_OMEGA", UF_OMEGA),
        ("UF_SHARE", UF_SHARE),
        ("UF_REWARD", UF_REWARD),
        ("UF_USED", UF_USED),
        ("UU_CHI", UU_CHI),
        ("UU_LOST", UU_LOST),
        ("UU_DEPLETED", UU_DEPLETED),
        ("UU_LOAD", UU_LOAD),
        ("UU_NBRS", UU_NBRS),
        ("UU_ALIVE", UU_ALIVE),
        ("PU_NTK", PU_NTK),
        ("PU_COV", PU_COV),
        ("MAXN", acp_gpu::env::MAX_UAVS),
    ] {
        assert_eq!(find(name) as usize, v, "{name}");
    }
    // The uniform struct: 36 four-byte fields on both sides.
    let fields = common
        .split("struct Params {")
        .nth(1)
        .unwrap()
        .split('}')
        .next()
        .unwrap()
        .matches(':')
        .count();
    assert_eq!(
        fields * 4,
        std::mem::size_of::<acp_gpu::gpu::env::GpuParams>()
    );
}

#[test]
fn specialised_poi_links_validate_for_every_supported_n() {
    use acp_gpu::gpu::{kernel::specialise, poi_links};
    for n in [1u32, 2, 13, 32, 33, 64] {
        let src = specialise(&poi_links::SHADER, &[("MAXN", n)]).unwrap();
        assert!(src.contains(&format!("const MAXN: u32 = {n}u;")));
        let s = Shader {
            stem: "poi_links",
            source: &src,
            bindings: poi_links::SHADER.bindings,
        };
        reflect(&s).unwrap_or_else(|e| panic!("N = {n}: {e}"));
    }
    assert!(specialise(&poi_links::SHADER, &[("NOPE", 1)]).is_err());
}
