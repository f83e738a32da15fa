fn main() {
    if let Err(e) = inpaint::run() {
        // One line, even when a library (ONNX Runtime) puts newlines in its message.
        let msg = format!("{e:#}");
        let msg: Vec<&str> = msg.split_whitespace().collect();
        eprintln!("inpaint: error: {}", msg.join(" "));
        std::process::exit(1);
    }
}
