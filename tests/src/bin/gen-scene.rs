//! `gen-scene`: the procedural demo port and its truth masks (see `gen-scene --help`).

fn main() {
    if let Err(e) = deocclude_tests::cli::run() {
        eprintln!("gen-scene: error: {e:#}");
        std::process::exit(1);
    }
}
