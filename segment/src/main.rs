fn main() {
    if let Err(e) = segment::run() {
        eprintln!("segment: error: {e:#}");
        std::process::exit(1);
    }
}
