//! Prints the `acp-gpu bench nn --backend cpu` JSON lines (until the CLI wires
//! `acp_gpu::nn::bench::bench_nn_cpu`): `cargo run --release --example bench_nn [envs] [mlp]`.

fn main() {
    let mut args = std::env::args().skip(1);
    let envs = args.next().and_then(|s| s.parse().ok()).unwrap_or(512);
    let arch = match args.next().as_deref() {
        Some("mlp") => acp_gpu::nn::Arch::Mlp,
        _ => acp_gpu::nn::Arch::Transformer,
    };
    match acp_gpu::nn::bench::bench_nn_cpu(arch, envs, 6, 100, 2.0) {
        Ok(lines) => lines.iter().for_each(|l| println!("{l}")),
        Err(e) => {
            eprintln!("error: {e}");
            std::process::exit(1);
        }
    }
}
