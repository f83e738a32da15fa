fn main() {
    if let Err(e) = texture_bake::run() {
        eprintln!("texture-bake: error: {e:#}");
        std::process::exit(1);
    }
}
