use clap::Parser;

#[tokio::main(flavor = "multi_thread", worker_threads = 2)]
async fn main() -> std::process::ExitCode {
    crt_bus::logging::init();
    let args = crt_node::cli::Args::parse();
    match crt_node::node::run(args).await {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(err) => {
            // `{:#}` prints the whole context chain: "cannot read model x.onnx: No such file".
            eprintln!("crt-node: error: {err:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
