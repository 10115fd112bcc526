//! Generates the `occugrasp.v1` protobuf and gRPC code from `proto/` with the
//! pure-Rust `protox` compiler (no system `protoc`), and writes the encoded
//! file descriptor set that gRPC server reflection serves.

use std::path::PathBuf;

use protox::prost::Message;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let proto = "proto/occugrasp/v1/planner.proto";
    println!("cargo:rerun-if-changed={proto}");
    let descriptors = protox::compile([proto], ["proto"])?;
    let out_dir = PathBuf::from(std::env::var("OUT_DIR")?);
    std::fs::write(
        out_dir.join("occugrasp_v1_descriptor.bin"),
        descriptors.encode_to_vec(),
    )?;
    tonic_prost_build::configure()
        .build_client(true)
        .build_server(true)
        // Zero-copy `bytes` fields: a 1280x720 cloud is 11 MB.
        .bytes(".occugrasp.v1")
        .codec_path("crate::service::codec::PlanCodec")
        .compile_fds(descriptors)?;
    Ok(())
}
