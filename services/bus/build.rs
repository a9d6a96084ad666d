//! Compiles `protos/crt/v1/*.proto` into Rust with prost. protox parses the schema in pure Rust,
//! so no system `protoc` is needed.
use std::path::PathBuf;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    // Read at run time, not baked in with `env!`: a build script binary cargo reuses from another
    // checkout of the same sources (a shared target directory) must still find this one's schema.
    let protos = PathBuf::from(std::env::var("CARGO_MANIFEST_DIR")?).join("../../protos");
    let schema = protos.join("crt/v1/messages.proto");
    println!("cargo:rerun-if-changed={}", schema.display());

    let descriptors = protox::compile([&schema], [&protos])?;
    prost_build::Config::new()
        // Maps (NodeHealth's counters by kind, its settings) as BTreeMap: sorted, so a report
        // encodes to the same bytes and prints in the same order every time.
        .btree_map(["."])
        // Pixels as `bytes::Bytes`: decoded from a `Bytes` payload they are a view into it (a
        // shared-memory buffer or the transport's own), not a copy; see `subscriber.rs`.
        .bytes([".crt.v1.Image.data"])
        .compile_fds(descriptors)?;
    Ok(())
}
