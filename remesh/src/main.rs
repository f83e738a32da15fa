fn main() {
    if let Err(e) = remesh::run() {
        eprintln!("remesh: error: {e:#}");
        std::process::exit(1);
    }
}
