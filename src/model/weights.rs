//! Weight I/O in the PyTorch / Hugging Face layout, for any Burn module.
//!
//! A module's parameter paths are its field names (`layer.3.attention.q_proj.weight`), so a
//! module tree that mirrors the Hugging Face tree maps onto a safetensors file with no
//! translation table. Only two layout rules differ from PyTorch and are applied here: Burn's
//! `Linear` stores its weight as `[in, out]` (PyTorch `[out, in]`), and `LayerNorm` names its
//! parameters `gamma`/`beta` (PyTorch `weight`/`bias`).

use std::collections::BTreeMap;
use std::fmt;
use std::path::{Path, PathBuf};

use burn::module::{Module, ModuleMapper, ModuleVisitor, Param};
use burn::tensor::{Tensor, TensorData};
use safetensors::{Dtype, SafeTensors};

/// A tensor on the host in PyTorch layout (row-major, f32).
#[derive(Debug, Clone, PartialEq)]
pub struct HostTensor {
    pub shape: Vec<usize>,
    pub data: Vec<f32>,
}

impl HostTensor {
    pub fn new(shape: Vec<usize>, data: Vec<f32>) -> Self {
        assert_eq!(
            shape.iter().product::<usize>(),
            data.len(),
            "shape/data mismatch"
        );
        Self { shape, data }
    }

    pub fn from_tensor<const D: usize>(t: &Tensor<D>) -> Self {
        let shape = t.dims().to_vec();
        let data = t.to_data().try_into_vec_as::<f32>().expect("f32 data");
        Self { shape, data }
    }

    pub fn to_tensor<const D: usize>(&self, device: &burn::tensor::Device) -> Tensor<D> {
        Tensor::from_data(
            TensorData::new(self.data.clone(), self.shape.clone()),
            device,
        )
    }

    fn transposed_2d(&self) -> Self {
        let (r, c) = (self.shape[0], self.shape[1]);
        let mut out = vec![0.0; self.data.len()];
        for i in 0..r {
            for j in 0..c {
                out[j * r + i] = self.data[i * c + j];
            }
        }
        Self::new(vec![c, r], out)
    }
}

/// Tensors by PyTorch name.
pub type TensorMap = BTreeMap<String, HostTensor>;
/// Safetensors string metadata.
pub type Metadata = BTreeMap<String, String>;

/// Everything wrong with a weight set, listed at once so a user fixes a file in one go.
#[derive(Debug, Default, Clone, PartialEq)]
pub struct WeightMismatch {
    pub source: String,
    /// Expected by the module, absent from the file: (name, expected shape).
    pub missing: Vec<(String, Vec<usize>)>,
    /// In the file, unknown to the module: (name, shape in file).
    pub unexpected: Vec<(String, Vec<usize>)>,
    /// Present with the wrong shape: (name, expected, found).
    pub mis_shaped: Vec<(String, Vec<usize>, Vec<usize>)>,
}

impl WeightMismatch {
    pub fn is_empty(&self) -> bool {
        self.missing.is_empty() && self.unexpected.is_empty() && self.mis_shaped.is_empty()
    }
}

impl fmt::Display for WeightMismatch {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "weights in {} do not match the model ({} missing, {} unexpected, {} mis-shaped)",
            self.source,
            self.missing.len(),
            self.unexpected.len(),
            self.mis_shaped.len()
        )?;
        for (n, s) in &self.missing {
            writeln!(f, "  missing     {n} {s:?}")?;
        }
        for (n, s) in &self.unexpected {
            writeln!(f, "  unexpected  {n} {s:?}")?;
        }
        for (n, e, g) in &self.mis_shaped {
            writeln!(f, "  mis-shaped  {n}: model {e:?}, file {g:?}")?;
        }
        Ok(())
    }
}

#[derive(Debug, thiserror::Error)]
pub enum WeightsError {
    #[error("cannot read {path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{path} is not a valid safetensors file: {message}")]
    Format { path: PathBuf, message: String },
    #[error("{path}: tensor {name} has unsupported dtype {dtype}")]
    Dtype {
        path: PathBuf,
        name: String,
        dtype: String,
    },
    #[error("{0}")]
    Mismatch(WeightMismatch),
}

/// Per-parameter name translation between Burn's module tree and PyTorch's.
fn torch_name(path: &[String], container: &str) -> String {
    let mut parts: Vec<&str> = path.iter().map(String::as_str).collect();
    if container == "Struct:LayerNorm" {
        if let Some(last) = parts.last_mut() {
            *last = match *last {
                "gamma" => "weight",
                "beta" => "bias",
                other => other,
            };
        }
    }
    parts.join(".")
}

fn is_linear_weight(path: &[String], container: &str) -> bool {
    container == "Struct:Linear" && path.last().is_some_and(|p| p == "weight")
}

#[derive(Default)]
struct PathStack {
    names: Vec<String>,
    containers: Vec<String>,
}

impl PathStack {
    fn enter(&mut self, name: &str, container: &str) {
        self.names.push(name.to_string());
        self.containers.push(container.to_string());
    }
    fn exit(&mut self) {
        self.names.pop();
        self.containers.pop();
    }
    fn current(&self) -> (String, bool) {
        let container = self.containers.last().map(String::as_str).unwrap_or("");
        (
            torch_name(&self.names, container),
            is_linear_weight(&self.names, container),
        )
    }
}

/// What a walk over the module sees of one parameter, with its rank erased.
struct ParamView<'a> {
    /// PyTorch name.
    name: String,
    /// A Burn `Linear` weight (stored `[in, out]`, PyTorch `[out, in]`).
    linear: bool,
    /// Burn-layout shape, known without initializing the parameter.
    shape: Vec<usize>,
    value: &'a dyn Fn() -> HostTensor,
    grad: &'a dyn Fn(&burn::tensor::Gradients) -> Option<HostTensor>,
}

impl ParamView<'_> {
    fn torch_shape(&self) -> Vec<usize> {
        let mut s = self.shape.clone();
        if self.linear {
            s.reverse();
        }
        s
    }

    fn torch_layout(&self, t: HostTensor) -> HostTensor {
        if self.linear {
            t.transposed_2d()
        } else {
            t
        }
    }
}

/// Calls `f` for every float parameter of `module`, in module order.
fn walk<M: Module>(module: &M, f: impl FnMut(ParamView<'_>)) {
    struct Walk<F> {
        stack: PathStack,
        f: F,
    }
    impl<F: FnMut(ParamView<'_>)> ModuleVisitor for Walk<F> {
        fn enter_module(&mut self, name: &str, container_type: &str) {
            self.stack.enter(name, container_type);
        }
        fn exit_module(&mut self, _name: &str, _container_type: &str) {
            self.stack.exit();
        }
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            let (name, linear) = self.stack.current();
            let value = || HostTensor::from_tensor(&param.val());
            let grad = |g: &burn::tensor::Gradients| {
                param.val().grad(g).map(|t| HostTensor::from_tensor(&t))
            };
            (self.f)(ParamView {
                name,
                linear,
                shape: param.lazy_shape().to_vec(),
                value: &value,
                grad: &grad,
            });
        }
    }
    module.visit(&mut Walk {
        stack: PathStack::default(),
        f,
    });
}

/// The module's parameters under their PyTorch names and layout.
pub fn collect<M: Module>(module: &M) -> BTreeMap<String, HostTensor> {
    let mut out = BTreeMap::new();
    walk(module, |p| {
        let t = p.torch_layout((p.value)());
        out.insert(p.name, t);
    });
    out
}

/// Initializes every lazily initialized parameter now. Burn draws a parameter's initial value
/// on first use, separately in each copy made before that (`valid()`, `train()`), so a module
/// copied for another thread must be initialized first or the copies differ.
pub fn initialize<M: Module>(module: &M) {
    struct Init;
    impl ModuleVisitor for Init {
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            let _ = param.val();
        }
    }
    module.visit(&mut Init);
}

/// Gradients of the module's parameters under their PyTorch names and layout (parameters
/// without a gradient are absent).
pub fn collect_grads<M: Module>(
    module: &M,
    grads: &burn::tensor::Gradients,
) -> BTreeMap<String, HostTensor> {
    let mut out = BTreeMap::new();
    walk(module, |p| {
        if let Some(g) = (p.grad)(grads) {
            let t = p.torch_layout(g);
            out.insert(p.name, t);
        }
    });
    out
}

/// Names and PyTorch-layout shapes the module expects, without reading values.
pub fn expected_shapes<M: Module>(module: &M) -> BTreeMap<String, Vec<usize>> {
    let mut out = BTreeMap::new();
    walk(module, |p| {
        out.insert(p.name.clone(), p.torch_shape());
    });
    out
}

struct Apply<'a> {
    stack: PathStack,
    tensors: &'a BTreeMap<String, HostTensor>,
}

impl ModuleMapper for Apply<'_> {
    fn enter_module(&mut self, name: &str, container_type: &str) {
        self.stack.enter(name, container_type);
    }
    fn exit_module(&mut self, _name: &str, _container_type: &str) {
        self.stack.exit();
    }
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let (name, linear) = self.stack.current();
        let Some(host) = self.tensors.get(&name) else {
            return param;
        };
        let host = if linear {
            host.transposed_2d()
        } else {
            host.clone()
        };
        param.map(|old| {
            let grad = old.is_require_grad();
            host.to_tensor::<D>(&old.device()).set_require_grad(grad)
        })
    }
}

/// Loads `tensors` (PyTorch names and layout) into `module`.
///
/// Strict: any missing, unexpected or mis-shaped tensor fails with one error listing all of them
/// (`source` names the file in the message). With `strict = false`, missing and unexpected
/// tensors are tolerated (the module keeps its values) but shapes must still agree.
pub fn load<M: Module>(
    module: M,
    tensors: &BTreeMap<String, HostTensor>,
    strict: bool,
    source: &str,
) -> Result<M, WeightsError> {
    let expected = expected_shapes(&module);
    let mut report = WeightMismatch {
        source: source.to_string(),
        ..Default::default()
    };
    for (name, shape) in &expected {
        match tensors.get(name) {
            None => report.missing.push((name.clone(), shape.clone())),
            Some(t) if &t.shape != shape => {
                report
                    .mis_shaped
                    .push((name.clone(), shape.clone(), t.shape.clone()))
            }
            Some(_) => {}
        }
    }
    for (name, t) in tensors {
        if !expected.contains_key(name) {
            report.unexpected.push((name.clone(), t.shape.clone()));
        }
    }
    if !strict {
        report.missing.clear();
        report.unexpected.clear();
    }
    if !report.is_empty() {
        return Err(WeightsError::Mismatch(report));
    }
    let mut mapper = Apply {
        stack: PathStack::default(),
        tensors,
    };
    Ok(module.map(&mut mapper))
}

/// Reads every tensor of a safetensors file as f32 (f16, bf16 and f64 are converted), with
/// the file's metadata.
pub fn read_safetensors(path: &Path) -> Result<(TensorMap, Metadata), WeightsError> {
    let bytes = std::fs::read(path).map_err(|source| WeightsError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    parse_safetensors(&bytes, path)
}

/// As [`read_safetensors`], from bytes already in memory (`path` only names them in errors).
pub fn parse_safetensors(bytes: &[u8], path: &Path) -> Result<(TensorMap, Metadata), WeightsError> {
    let format = |e: safetensors::SafeTensorError| WeightsError::Format {
        path: path.to_path_buf(),
        message: e.to_string(),
    };
    let (_, meta) = SafeTensors::read_metadata(bytes).map_err(format)?;
    let metadata: BTreeMap<String, String> = meta
        .metadata()
        .clone()
        .map(|m| m.into_iter().collect())
        .unwrap_or_default();
    let st = SafeTensors::deserialize(bytes).map_err(format)?;
    let mut out = BTreeMap::new();
    for (name, view) in st.tensors() {
        let raw = view.data();
        let data: Vec<f32> = match view.dtype() {
            Dtype::F32 => raw
                .chunks_exact(4)
                .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                .collect(),
            Dtype::F16 => raw
                .chunks_exact(2)
                .map(|b| half::f16::from_le_bytes([b[0], b[1]]).to_f32())
                .collect(),
            Dtype::BF16 => raw
                .chunks_exact(2)
                .map(|b| half::bf16::from_le_bytes([b[0], b[1]]).to_f32())
                .collect(),
            Dtype::F64 => raw
                .chunks_exact(8)
                .map(|b| f64::from_le_bytes(b.try_into().unwrap()) as f32)
                .collect(),
            other => {
                return Err(WeightsError::Dtype {
                    path: path.to_path_buf(),
                    name,
                    dtype: format!("{other:?}"),
                })
            }
        };
        out.insert(name, HostTensor::new(view.shape().to_vec(), data));
    }
    Ok((out, metadata))
}

/// Storage precision of a written file.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Precision {
    #[default]
    F32,
    F16,
}

/// Serializes tensors (PyTorch layout) and metadata to safetensors bytes.
pub fn to_safetensors_bytes(
    tensors: &BTreeMap<String, HostTensor>,
    metadata: &BTreeMap<String, String>,
    precision: Precision,
) -> Vec<u8> {
    let encoded: Vec<(String, Vec<usize>, Vec<u8>)> = tensors
        .iter()
        .map(|(n, t)| {
            let bytes = match precision {
                Precision::F32 => t.data.iter().flat_map(|v| v.to_le_bytes()).collect(),
                Precision::F16 => t
                    .data
                    .iter()
                    .flat_map(|v| half::f16::from_f32(*v).to_le_bytes())
                    .collect(),
            };
            (n.clone(), t.shape.clone(), bytes)
        })
        .collect();
    let dtype = match precision {
        Precision::F32 => Dtype::F32,
        Precision::F16 => Dtype::F16,
    };
    let views: Vec<(String, safetensors::tensor::TensorView<'_>)> = encoded
        .iter()
        .map(|(n, s, b)| {
            let view = safetensors::tensor::TensorView::new(dtype, s.clone(), b).expect("view");
            (n.clone(), view)
        })
        .collect();
    let meta: std::collections::HashMap<String, String> = metadata
        .iter()
        .map(|(k, v)| (k.clone(), v.clone()))
        .collect();
    let meta = (!meta.is_empty()).then_some(meta);
    safetensors::serialize(views, meta).expect("serialize safetensors")
}

/// Writes a safetensors file atomically: a crash leaves either the old file or the new one,
/// never a torn one (temp file in the same folder, fsync, rename).
pub fn write_safetensors(
    path: &Path,
    tensors: &BTreeMap<String, HostTensor>,
    metadata: &BTreeMap<String, String>,
    precision: Precision,
) -> std::io::Result<()> {
    let bytes = to_safetensors_bytes(tensors, metadata, precision);
    write_atomic(path, &bytes)
}

/// Temp file + fsync + rename in the destination folder.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    use std::io::Write;
    let dir = path.parent().filter(|p| !p.as_os_str().is_empty());
    let dir = dir.unwrap_or_else(|| Path::new("."));
    std::fs::create_dir_all(dir)?;
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let tmp = dir.join(format!(".{name}.tmp-{}", std::process::id()));
    {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
    }
    std::fs::rename(&tmp, path)?;
    if let Ok(d) = std::fs::File::open(dir) {
        let _ = d.sync_all();
    }
    Ok(())
}
