fn main() {
    if let Err(e) = inpaint::run() {
        eprintln!("inpaint: error: {e:#}");
        std::process::exit(1);
    }
}
