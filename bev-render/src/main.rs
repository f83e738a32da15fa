fn main() {
    if let Err(e) = bev_render::run() {
        eprintln!("bev-render: error: {e:#}");
        std::process::exit(1);
    }
}
