//! The kernel wrapper: caching, 2D folding of large dispatches, errors instead of wgpu panics.

mod common;
use acp_gpu::gpu::{Binding, GpuError, Shader};
use wgpu::util::DeviceExt;

static DOUBLE: Shader = Shader {
    stem: "test_double",
    source: r#"
@group(0) @binding(0) var<uniform> n: vec4<u32>;
@group(0) @binding(1) var<storage, read> x: array<u32>;
@group(0) @binding(2) var<storage, read_write> y: array<u32>;
@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = gid.x + gid.y * nwg.x * 64u;
    if (i >= n.x) { return; }
    y[i] = x[i] * 2u + 1u;
}
"#,
    bindings: &[
        Binding::uniform("n"),
        Binding::read("x"),
        Binding::read_write("y"),
    ],
};

#[test]
fn large_dispatch_folds_into_2d_and_covers_every_thread() {
    let Some(ctx) = common::gpu("large_dispatch_folds_into_2d_and_covers_every_thread") else {
        return;
    };
    let k = ctx.kernel(&DOUBLE, "main").expect("kernel");
    assert_eq!(k.workgroup_size, 64);
    // More workgroups than one dimension allows (65 535 on lavapipe), and a ragged tail.
    let n: u32 = (ctx.limits.max_compute_workgroups_per_dimension + 3) * 64 + 17;
    let (gx, gy) = k.grid(&ctx, n as u64).unwrap();
    assert!(gy >= 2, "expected a 2D grid, got {gx} x {gy}");
    let xs: Vec<u32> = (0..n).collect();
    let d = &ctx.device;
    let nb = d.create_buffer_init(&wgpu::util::BufferInitDescriptor {
        label: None,
        contents: bytemuck::cast_slice(&[n, 0, 0, 0]),
        usage: wgpu::BufferUsages::UNIFORM,
    });
    let xb = d.create_buffer_init(&wgpu::util::BufferInitDescriptor {
        label: None,
        contents: bytemuck::cast_slice(&xs),
        usage: wgpu::BufferUsages::STORAGE,
    });
    let yb = acp_gpu::gpu::buffers::storage(&ctx, "y", n as u64 * 4);
    let bg = k.bind_group(&ctx, &[&nb, &xb, &yb]);
    let mut enc = d.create_command_encoder(&Default::default());
    {
        let mut pass = enc.begin_compute_pass(&Default::default());
        k.dispatch(&ctx, &mut pass, &bg, n as u64).unwrap();
    }
    ctx.queue.submit([enc.finish()]);
    let mut ys = vec![0u32; n as usize];
    acp_gpu::gpu::buffers::read_into(&ctx, &yb, 0, &mut ys).unwrap();
    let bad = ys
        .iter()
        .enumerate()
        .filter(|(i, &y)| y != 2 * *i as u32 + 1)
        .count();
    assert_eq!(bad, 0, "{bad} of {n} threads wrote a wrong value");
    // Cached: the same Arc comes back.
    let k2 = ctx.kernel(&DOUBLE, "main").unwrap();
    assert!(std::sync::Arc::ptr_eq(&k, &k2));
}

#[test]
fn bad_shader_or_binding_is_an_error_not_a_panic() {
    let Some(ctx) = common::gpu("bad_shader_or_binding_is_an_error_not_a_panic") else {
        return;
    };
    static WRONG: Shader = Shader {
        stem: "test_wrong_bindings",
        source: DOUBLE.source,
        bindings: &[
            Binding::uniform("n"),
            Binding::read_write("x"),
            Binding::read_write("y"),
        ],
    };
    match ctx.kernel(&WRONG, "main") {
        Err(GpuError::Shader { reason, .. }) => assert!(reason.contains("`x`"), "{reason}"),
        other => panic!("expected a binding mismatch, got {other:?}"),
    }
    assert!(matches!(
        ctx.kernel(&DOUBLE, "nope"),
        Err(GpuError::Shader { .. })
    ));
    static SYNTAX: Shader = Shader {
        stem: "test_syntax",
        source: "fn main( {",
        bindings: &[],
    };
    assert!(matches!(
        ctx.kernel(&SYNTAX, "main"),
        Err(GpuError::Shader { .. })
    ));
}

#[test]
fn info_lists_the_adapter_in_use() {
    let Some(ctx) = common::gpu("info_lists_the_adapter_in_use") else {
        return;
    };
    let all = acp_gpu::gpu::list_adapters();
    eprintln!("{}", serde_json::to_string_pretty(&all).unwrap());
    let me = all
        .iter()
        .find(|a| a.name == ctx.info.name)
        .expect("the context's adapter is listed");
    assert_eq!(me.software, ctx.is_software());
    assert!(me.max_storage_buffer_binding_size >= 128 << 20);
}
