//! ONNX Runtime, initialised in one place for every stage that runs a model (`segment`'s
//! YOLO-seg backend, `inpaint`'s LaMa-style backend).
//!
//! The runtime is a shared library loaded at run time (`ort` with `load-dynamic`), never
//! downloaded at build time. It is looked up, in order:
//! 1. the file named by the environment variable `ORT_DYLIB_PATH`;
//! 2. `.ort/onnxruntime/capi/libonnxruntime.so.*` (what `pip install --no-deps --target .ort
//!    onnxruntime==1.31.1` leaves) in the current folder or any folder above it, so that
//!    both the repository root and a crate folder (where `cargo test` runs) find it.
//!
//! `ort::init()` panics when the library cannot be opened; this module goes through the
//! init-from-path API instead, so a missing runtime or model is an ordinary [`Error`]
//! whose message says what to install or set.

use crate::error::{Error, Result};
use ort::session::Session;
use ort::value::Tensor;
use std::borrow::Cow;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Mutex;

pub use ort;

/// Environment variable naming the ONNX Runtime shared library.
pub const DYLIB_ENV: &str = "ORT_DYLIB_PATH";

/// Largest fixed-size model input [`Model::open`] accepts (elements): three channels of
/// the largest raster any reader accepts ([`crate::raster::MAX_PIXELS`]).
pub const MAX_INPUT_ELEMENTS: u64 = 3 * crate::raster::MAX_PIXELS;

/// Where `pip install --no-deps --target .ort onnxruntime` puts the library.
const LOCAL_DIR: &str = ".ort/onnxruntime/capi";

const INSTALL_HINT: &str = "install it with `pip install --no-deps --target .ort \
                            onnxruntime==1.31.1` in the repository root, or set \
                            ORT_DYLIB_PATH to libonnxruntime.so";

/// The library file that [`environment`] would load, without loading it.
pub fn find_runtime() -> Result<PathBuf> {
    if let Some(v) = std::env::var_os(DYLIB_ENV).filter(|v| !v.is_empty()) {
        let p = PathBuf::from(v);
        if p.is_file() {
            return Ok(p);
        }
        return Err(Error::invalid(format!(
            "ONNX Runtime: {DYLIB_ENV}={} is not a file; {INSTALL_HINT}",
            p.display()
        )));
    }
    let cwd = std::env::current_dir().map_err(|e| Error::io(".", e))?;
    for dir in cwd.ancestors() {
        if let Some(p) = local_library(&dir.join(LOCAL_DIR)) {
            return Ok(p);
        }
    }
    Err(Error::invalid(format!(
        "ONNX Runtime not found: {DYLIB_ENV} is not set and there is no \
         {LOCAL_DIR}/libonnxruntime.so.* in {} or above; {INSTALL_HINT}",
        cwd.display()
    )))
}

/// The most specific `libonnxruntime.so.X.Y.Z` in `dir` (the wheel ships only that one, but
/// a hand-made folder may add `libonnxruntime.so` links).
fn local_library(dir: &Path) -> Option<PathBuf> {
    let rd = std::fs::read_dir(dir).ok()?;
    let mut found: Vec<PathBuf> = rd
        .filter_map(|e| e.ok())
        .map(|e| e.path())
        .filter(|p| {
            p.is_file()
                && p.file_name().and_then(|n| n.to_str()).is_some_and(|n| {
                    n.starts_with("libonnxruntime.so")
                        || (n.starts_with("libonnxruntime") && n.ends_with(".dylib"))
                })
        })
        .collect();
    // Longest name = most specific version; ties broken by name for determinism.
    found.sort_by_key(|p| (p.as_os_str().len(), p.clone()));
    found.pop()
}

static ENV: Mutex<Option<ort::environment::Environment>> = Mutex::new(None);

/// The process-wide ONNX Runtime environment, loading the library on first use.
pub fn environment() -> Result<ort::environment::Environment> {
    let mut guard = ENV.lock().unwrap_or_else(|p| p.into_inner());
    if let Some(env) = guard.as_ref() {
        return Ok(env.clone());
    }
    let lib = find_runtime()?;
    let builder = ort::init_from(&lib).map_err(|e| {
        Error::invalid(format!(
            "ONNX Runtime: cannot load {}: {e}; {INSTALL_HINT}",
            lib.display()
        ))
    })?;
    let env = builder
        .with_name("deocclude")
        .with_telemetry(false)
        .build()
        .map_err(|e| Error::invalid(format!("ONNX Runtime ({}): {e}", lib.display())))?;
    *guard = Some(env.clone());
    Ok(env)
}

/// The first line of an ONNX Runtime message (some span several, with a stack).
fn one_line(s: &str) -> &str {
    s.lines().next().unwrap_or("").trim()
}

/// Whether the runtime can be loaded here (tests skip themselves when it cannot).
pub fn available() -> bool {
    environment().is_ok()
}

/// Element type, shape and name of a model input or output. Dynamic dimensions are −1.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TensorInfo {
    pub name: String,
    /// ONNX element type as ONNX Runtime names it (`Float32`, `Uint8`, …); `None` for a
    /// non-tensor value (sequence, map).
    pub elem: Option<String>,
    pub shape: Vec<i64>,
}

impl TensorInfo {
    pub fn is_f32(&self) -> bool {
        self.elem.as_deref() == Some("Float32")
    }
}

impl std::fmt::Display for TensorInfo {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let dims: Vec<String> = self
            .shape
            .iter()
            .map(|&d| if d < 0 { "?".into() } else { d.to_string() })
            .collect();
        write!(
            f,
            "{} {} [{}]",
            self.name,
            self.elem.as_deref().unwrap_or("non-tensor"),
            dims.join(", ")
        )
    }
}

/// An f32 tensor returned by [`Model::run_f32`].
#[derive(Debug, Clone, PartialEq)]
pub struct OutputF32 {
    pub name: String,
    pub shape: Vec<usize>,
    pub data: Vec<f32>,
}

/// Where a session runs (`--device`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[cfg_attr(feature = "cli", derive(clap::ValueEnum))]
#[serde(rename_all = "lowercase")]
pub enum Device {
    /// ONNX Runtime's default CPU execution provider.
    #[default]
    Cpu,
    /// ONNX Runtime's CUDA execution provider (the `onnxruntime-gpu` wheel and a CUDA
    /// runtime); a session that cannot register it is an error, not a silent CPU run.
    Cuda,
}

/// How a session is built.
#[derive(Debug, Clone, Copy, Default)]
pub struct SessionOptions {
    /// Threads inside one operator; 0 lets ONNX Runtime decide (all cores).
    pub intra_threads: usize,
    pub device: Device,
}

/// A loaded model: an ONNX Runtime session plus the path it came from, for messages.
#[derive(Debug)]
pub struct Model {
    path: PathBuf,
    session: Session,
}

fn outlet_info(o: &ort::value::Outlet) -> TensorInfo {
    let dt = o.dtype();
    TensorInfo {
        name: o.name().to_string(),
        elem: dt.tensor_type().map(|t| format!("{t:?}")),
        shape: dt
            .tensor_shape()
            .map(|s| s.iter().copied().collect())
            .unwrap_or_default(),
    }
}

impl Model {
    /// Loads `path` into a new session. A missing file, a file ONNX Runtime cannot parse and
    /// a missing runtime are each a one-line error naming what is wrong.
    pub fn open(path: &Path, opts: SessionOptions) -> Result<Self> {
        let meta = std::fs::metadata(path).map_err(|e| Error::io(path, e))?;
        if !meta.is_file() {
            return Err(Error::format(path, "model path is not a file"));
        }
        if meta.len() == 0 {
            return Err(Error::format(path, "not an ONNX model: the file is empty"));
        }
        let env = environment()?;
        let rt = |e: &dyn std::fmt::Display| Error::format(path, format!("ONNX Runtime: {e}"));
        let mut builder = Session::builder(&env).map_err(|e| rt(&e))?;
        if opts.intra_threads > 0 {
            builder = builder
                .with_intra_threads(opts.intra_threads)
                .map_err(|e| rt(&e))?;
        }
        if opts.device == Device::Cuda {
            let cuda = ort::ep::CUDA::default().build().error_on_failure();
            builder = builder.with_execution_providers([cuda]).map_err(|e| {
                Error::invalid(format!(
                    "--device cuda: ONNX Runtime's CUDA execution provider is not available \
                     ({}); it needs the onnxruntime-gpu wheel (ORT_DYLIB_PATH) and a CUDA \
                     runtime with a GPU, or use --device cpu",
                    one_line(&e.to_string())
                ))
            })?;
        }
        let session = builder.commit_from_file(path).map_err(|e| {
            Error::format(
                path,
                format!("not an ONNX model ONNX Runtime can load: {e}"),
            )
        })?;
        let model = Model {
            path: path.to_path_buf(),
            session,
        };
        // A stage allocates a model's input before it runs it: a forged fixed shape
        // ([1, 3, 102400, 102400]) must be refused here, not end in an abort.
        for t in model.inputs() {
            let n = t
                .shape
                .iter()
                .filter(|&&d| d > 0)
                .fold(1u64, |n, &d| n.saturating_mul(d as u64));
            if n > MAX_INPUT_ELEMENTS {
                return Err(Error::Limit {
                    path: path.to_path_buf(),
                    what: "model input element count",
                    value: n,
                    limit: MAX_INPUT_ELEMENTS,
                });
            }
        }
        Ok(model)
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    pub fn inputs(&self) -> Vec<TensorInfo> {
        self.session.inputs().iter().map(outlet_info).collect()
    }

    pub fn outputs(&self) -> Vec<TensorInfo> {
        self.session.outputs().iter().map(outlet_info).collect()
    }

    /// All custom metadata (`metadata_props` of the ONNX file), e.g. Ultralytics' `names`,
    /// `stride`, `imgsz`, `task`.
    pub fn custom_metadata(&self) -> Result<BTreeMap<String, String>> {
        let rt = |e: ort::Error| Error::format(&self.path, format!("model metadata: {e}"));
        let md = self.session.metadata().map_err(rt)?;
        let mut out = BTreeMap::new();
        for k in md.custom_keys().map_err(rt)? {
            if let Some(v) = md.custom(&k) {
                out.insert(k, v);
            }
        }
        Ok(out)
    }

    /// One custom metadata value, `None` when the key is absent.
    pub fn metadata(&self, key: &str) -> Result<Option<String>> {
        let md = self
            .session
            .metadata()
            .map_err(|e| Error::format(&self.path, format!("model metadata: {e}")))?;
        Ok(md.custom(key))
    }

    /// Class names from Ultralytics' `names` metadata, if present.
    pub fn class_names(&self) -> Result<Option<BTreeMap<usize, String>>> {
        match self.metadata("names")? {
            None => Ok(None),
            Some(s) => parse_names(&s)
                .map(Some)
                .map_err(|e| Error::format(&self.path, format!("metadata `names`: {e}"))),
        }
    }

    /// The session, for callers that need typed inputs other than f32.
    pub fn session_mut(&mut self) -> &mut Session {
        &mut self.session
    }

    /// Runs the model on f32 inputs `(name, shape, data)` and returns every output, which
    /// must be f32 tensors, in the model's output order.
    pub fn run_f32(&mut self, inputs: &[(&str, &[usize], &[f32])]) -> Result<Vec<OutputF32>> {
        let path = self.path.clone();
        let rt = |e: ort::Error| Error::format(&path, format!("inference failed: {e}"));
        let mut values: Vec<(Cow<'_, str>, ort::session::SessionInputValue<'_>)> = vec![];
        for (name, shape, data) in inputs {
            let n: usize = shape.iter().product();
            if n != data.len() {
                return Err(Error::invalid(format!(
                    "input {name}: shape {shape:?} needs {n} values, got {}",
                    data.len()
                )));
            }
            let t = Tensor::from_array((shape.to_vec(), data.to_vec())).map_err(rt)?;
            values.push((Cow::Owned(name.to_string()), t.into()));
        }
        let names: Vec<String> = self
            .session
            .outputs()
            .iter()
            .map(|o| o.name().to_string())
            .collect();
        let outputs = self.session.run(values).map_err(rt)?;
        let mut out = Vec::with_capacity(names.len());
        for name in names {
            let v = outputs.get(&name).ok_or_else(|| {
                Error::format(&path, format!("output {name} missing from the results"))
            })?;
            let (shape, data) = v.try_extract_tensor::<f32>().map_err(|e| {
                Error::format(&path, format!("output {name} is not an f32 tensor: {e}"))
            })?;
            out.push(OutputF32 {
                name,
                shape: shape.iter().map(|&d| d.max(0) as usize).collect(),
                data: data.to_vec(),
            });
        }
        Ok(out)
    }
}

/// Parses a class-name table as Ultralytics writes it into ONNX metadata — a Python dict
/// literal `{0: 'person', 1: 'bicycle'}` — and also JSON objects `{"0": "a"}` and lists
/// `['a', 'b']`.
pub fn parse_names(s: &str) -> std::result::Result<BTreeMap<usize, String>, String> {
    let mut p = Lex {
        s: s.trim().as_bytes(),
        i: 0,
    };
    let mut out = BTreeMap::new();
    p.ws();
    match p.peek() {
        Some(b'{') => {
            p.i += 1;
            loop {
                p.ws();
                if p.eat(b'}') {
                    break;
                }
                let key = match p.peek() {
                    Some(b'\'' | b'"') => p.string()?,
                    _ => p.number()?,
                };
                let id: usize = key
                    .trim()
                    .parse()
                    .map_err(|_| format!("class id {key:?} is not a non-negative integer"))?;
                p.ws();
                if !p.eat(b':') {
                    return Err(format!("expected ':' at byte {}", p.i));
                }
                p.ws();
                let name = p.string()?;
                if out.insert(id, name).is_some() {
                    return Err(format!("class id {id} appears twice"));
                }
                p.ws();
                if !p.eat(b',') {
                    p.ws();
                    if !p.eat(b'}') {
                        return Err(format!("expected ',' or '}}' at byte {}", p.i));
                    }
                    break;
                }
            }
        }
        Some(b'[') => {
            p.i += 1;
            loop {
                p.ws();
                if p.eat(b']') {
                    break;
                }
                let name = p.string()?;
                out.insert(out.len(), name);
                p.ws();
                if !p.eat(b',') {
                    p.ws();
                    if !p.eat(b']') {
                        return Err(format!("expected ',' or ']' at byte {}", p.i));
                    }
                    break;
                }
            }
        }
        _ => return Err("expected a dict {id: 'name', ...} or a list".into()),
    }
    p.ws();
    if p.i != p.s.len() {
        return Err(format!("trailing characters at byte {}", p.i));
    }
    Ok(out)
}

struct Lex<'a> {
    s: &'a [u8],
    i: usize,
}

impl Lex<'_> {
    fn peek(&self) -> Option<u8> {
        self.s.get(self.i).copied()
    }
    fn ws(&mut self) {
        while self.peek().is_some_and(|c| c.is_ascii_whitespace()) {
            self.i += 1;
        }
    }
    fn eat(&mut self, c: u8) -> bool {
        if self.peek() == Some(c) {
            self.i += 1;
            true
        } else {
            false
        }
    }
    fn number(&mut self) -> std::result::Result<String, String> {
        let start = self.i;
        while self.peek().is_some_and(|c| c.is_ascii_digit()) {
            self.i += 1;
        }
        if start == self.i {
            return Err(format!("expected a class id at byte {start}"));
        }
        Ok(String::from_utf8_lossy(&self.s[start..self.i]).into_owned())
    }
    fn string(&mut self) -> std::result::Result<String, String> {
        let q = match self.peek() {
            Some(c @ (b'\'' | b'"')) => c,
            _ => return Err(format!("expected a quoted name at byte {}", self.i)),
        };
        self.i += 1;
        let mut out = Vec::new();
        loop {
            match self.peek() {
                None => return Err("unterminated string".into()),
                Some(c) if c == q => {
                    self.i += 1;
                    break;
                }
                Some(b'\\') => {
                    self.i += 1;
                    let c = self.peek().ok_or("unterminated escape")?;
                    out.push(match c {
                        b'n' => b'\n',
                        b't' => b'\t',
                        other => other,
                    });
                    self.i += 1;
                }
                Some(c) => {
                    out.push(c);
                    self.i += 1;
                }
            }
        }
        String::from_utf8(out).map_err(|_| "name is not UTF-8".into())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_ultralytics_names() {
        let m = parse_names("{0: 'plane', 1: 'ship', 10: \"small vehicle\", 2: 'it\\'s'}").unwrap();
        assert_eq!(m.len(), 4);
        assert_eq!(m[&0], "plane");
        assert_eq!(m[&10], "small vehicle");
        assert_eq!(m[&2], "it's");
        let m = parse_names("{\"0\": \"a\", \"1\": \"b\"}").unwrap();
        assert_eq!(m[&1], "b");
        let m = parse_names("['car', 'boat']").unwrap();
        assert_eq!(m[&1], "boat");
        assert!(parse_names("{0: 'a', 0: 'b'}").is_err());
        assert!(parse_names("{0: 'a'").is_err());
        assert!(parse_names("car, boat").is_err());
        assert!(parse_names("{-1: 'a'}").is_err());
    }

    #[test]
    fn missing_model_and_non_onnx_file_are_errors() {
        let dir = tempfile::tempdir().unwrap();
        let e = Model::open(&dir.path().join("none.onnx"), SessionOptions::default())
            .unwrap_err()
            .to_string();
        assert!(e.contains("none.onnx"), "{e}");
        let p = dir.path().join("bad.onnx");
        std::fs::write(&p, b"this is not a protobuf \xff\xff\xff").unwrap();
        match Model::open(&p, SessionOptions::default()) {
            Ok(_) => panic!("garbage accepted as a model"),
            // Either the runtime is missing here (clear error) or it refused the file.
            Err(e) => {
                let e = e.to_string();
                assert!(
                    e.contains("ONNX Runtime") || e.contains("ONNX model"),
                    "{e}"
                );
            }
        }
    }
}

#[cfg(test)]
mod model_tests {
    use super::*;

    /// Builds a one-node model with Python's `onnx`; `None` (the test skipped) when Python
    /// or the package is missing.
    pub(super) fn identity_model(dir: &Path) -> Option<PathBuf> {
        let out = dir.join("id.onnx");
        let script = r#"
import sys, onnx
from onnx import helper, TensorProto
x = helper.make_tensor_value_info('x', TensorProto.FLOAT, [1, 3, 'h', 'w'])
y = helper.make_tensor_value_info('y', TensorProto.FLOAT, [1, 3, 'h', 'w'])
g = helper.make_graph([helper.make_node('Neg', ['x'], ['y'])], 'g', [x], [y])
m = helper.make_model(g, opset_imports=[helper.make_opsetid('', 17)])
m.ir_version = 8
helper.set_model_props(m, {'names': "{0: 'car', 1: 'ship'}", 'task': 'test'})
onnx.save(m, sys.argv[1])
"#;
        let py = std::env::var("DEOCCLUDE_PYTHON").unwrap_or_else(|_| "python3".into());
        let ok = std::process::Command::new(&py)
            .args(["-c", script])
            .arg(&out)
            .output()
            .is_ok_and(|o| o.status.success());
        if !ok {
            crate::testkit::skip_current(&format!(
                "{py} cannot build a model with Python `onnx` (make setup installs it into .venv)"
            ));
        }
        ok.then_some(out)
    }

    #[test]
    fn runs_a_model_and_reads_its_metadata() {
        if let Err(e) = environment() {
            crate::testkit::skip_current(&format!("ONNX Runtime not available: {e}"));
            return;
        }
        let dir = tempfile::tempdir().unwrap();
        let Some(path) = identity_model(dir.path()) else {
            return;
        };
        let mut m = Model::open(
            &path,
            SessionOptions {
                intra_threads: 1,
                ..Default::default()
            },
        )
        .unwrap();
        let ins = m.inputs();
        assert_eq!(ins.len(), 1);
        assert_eq!(ins[0].shape, vec![1, 3, -1, -1]);
        assert!(ins[0].is_f32(), "{}", ins[0]);
        assert_eq!(m.outputs()[0].name, "y");
        let names = m.class_names().unwrap().unwrap();
        assert_eq!(names[&1], "ship");
        assert_eq!(m.metadata("task").unwrap().as_deref(), Some("test"));
        assert!(m.custom_metadata().unwrap().contains_key("names"));
        let data: Vec<f32> = (0..24).map(|i| i as f32).collect();
        let out = m.run_f32(&[("x", &[1, 3, 2, 4], &data)]).unwrap();
        assert_eq!(out[0].shape, vec![1, 3, 2, 4]);
        assert_eq!(out[0].data[5], -5.0);
        assert!(m.run_f32(&[("x", &[1, 3, 2, 4], &data[..5])]).is_err());
    }
}

#[cfg(test)]
mod device_tests {
    use super::*;

    /// `--device cuda` where ONNX Runtime has no usable CUDA execution provider (the CPU
    /// wheel, or no GPU): one line that says so and what to do. On a machine with the GPU
    /// wheel and a GPU the session opens and runs instead.
    #[test]
    fn cuda_without_its_runtime_is_a_one_line_error() {
        if let Err(e) = environment() {
            crate::testkit::skip_current(&format!("ONNX Runtime not available: {e}"));
            return;
        }
        let dir = tempfile::tempdir().unwrap();
        let Some(path) = super::model_tests::identity_model(dir.path()) else {
            return;
        };
        let opts = SessionOptions {
            intra_threads: 1,
            device: Device::Cuda,
        };
        match Model::open(&path, opts) {
            Ok(mut m) => {
                let out = m
                    .run_f32(&[("x", &[1, 3, 1, 1], &[1.0, 2.0, 3.0])])
                    .unwrap();
                assert_eq!(out[0].data, vec![-1.0, -2.0, -3.0]);
            }
            Err(e) => {
                let e = e.to_string();
                assert!(!e.contains('\n'), "one line: {e}");
                assert!(
                    e.contains("--device cuda") && e.contains("onnxruntime-gpu"),
                    "{e}"
                );
            }
        }
    }
}
