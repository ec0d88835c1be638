//! `vista-data convert recon`: RECON's HDF5 files → GNM folders, as visualnav-transformer's
//! `process_recon.py`: one trajectory per file (named after it), every row copied at
//! RECON's own rate — `images/rgb_left` row i → `i.jpg` (JPEG bytes copied as they are),
//! `jackal/position[:, :2]` and `jackal/yaw` → `traj_data.pkl` — with no resampling and no
//! backward-motion cut unless asked for (`--rate`, `--filter-backwards`).
//!
//! The files are read with the pure-Rust `hdf5-pure` crate: RECON stores each JPEG as one
//! element of a chunked, gzip-compressed dataset of fixed-length byte strings; opaque
//! elements, variable-length `uint8` sequences (`h5py.vlen_dtype(np.uint8)`, whose global-heap
//! objects are looked up here: the crate returns only their references) and decoded
//! `uint8 [T, H, W, 3]` frames are read too.

use std::path::{Path, PathBuf};
use std::time::Instant;

use hdf5_pure::Datatype;
use rayon::prelude::*;

use super::imaging::{self, ImageOptions};
use super::msgs::{ImageMsg, Pose2, StampNs};
use super::output::{self, Staging};
use super::rate::{self, PlanOptions};
use super::{bar, find_inputs, finish, ConvertError, Converted, Drops, OutputArgs, Summary};
use crate::data::config::SampleConfig;

pub const IMAGES: &str = "images/rgb_left";
pub const POSITION: &str = "jackal/position";
pub const YAW: &str = "jackal/yaw";
/// ViNT's end slack for RECON, 3 frames at 4 Hz (`datasets/gnm.toml`).
const END_SLACK_S: f64 = 0.75;

#[derive(Debug, Clone, clap::Args)]
pub struct ReconArgs {
    /// RECON HDF5 files, or folders searched recursively for *.hdf5 / *.h5 (the release's
    /// recon_release/).
    #[arg(required = true)]
    pub inputs: Vec<PathBuf>,
    /// Output dataset (folder) name.
    #[arg(long, default_value = "recon")]
    pub dataset: String,
    /// RECON's recording rate (Hz): consecutive rows are 1/rate apart (the paper's table:
    /// 4 Hz). `--rate` below it resamples with the GNM rule.
    #[arg(long, default_value_t = 4.0)]
    pub native_rate: f64,
    /// Cut trajectories at backward motion (process_recon.py does not).
    #[arg(long)]
    pub filter_backwards: bool,
    #[command(flatten)]
    pub out: OutputArgs,
}

/// One RECON file's frames (encoded or raw) and poses.
pub struct ReconFile {
    pub images: Frames,
    pub position: Vec<[f64; 2]>,
    pub yaw: Vec<f64>,
}

pub enum Frames {
    /// Encoded images (JPEG, PNG), one per row, padding removed.
    Encoded(Vec<Vec<u8>>),
    /// Decoded RGB frames: rows of `width × height × 3` bytes.
    Rgb {
        width: u32,
        height: u32,
        data: Vec<u8>,
    },
}

impl Frames {
    pub fn len(&self) -> usize {
        match self {
            Frames::Encoded(v) => v.len(),
            Frames::Rgb {
                width,
                height,
                data,
            } => data.len() / (*width as usize * *height as usize * 3).max(1),
        }
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    fn msg(&self, i: usize) -> ImageMsg<'_> {
        match self {
            Frames::Encoded(v) => ImageMsg::Compressed {
                format: "jpeg".into(),
                data: &v[i],
            },
            Frames::Rgb {
                width,
                height,
                data,
            } => {
                let n = *width as usize * *height as usize * 3;
                ImageMsg::Raw {
                    width: *width,
                    height: *height,
                    encoding: "rgb8".into(),
                    big_endian: false,
                    step: width * 3,
                    data: &data[i * n..(i + 1) * n],
                }
            }
        }
    }
}

fn field_err(path: &Path, field: &str, message: impl std::fmt::Display) -> ConvertError {
    ConvertError::BadField {
        path: path.to_owned(),
        field: field.into(),
        message: message.to_string(),
    }
}

/// Read the three datasets of one RECON file.
pub fn read_file(path: &Path) -> Result<ReconFile, ConvertError> {
    let f = hdf5_pure::File::open(path)
        .map_err(|e| field_err(path, "(file)", format!("not a readable HDF5 file: {e}")))?;
    let dataset = |name: &str| {
        f.dataset(name)
            .map_err(|e| field_err(path, name, format!("missing or unreadable: {e}")))
    };
    let pos_ds = dataset(POSITION)?;
    let shape = pos_ds.shape().map_err(|e| field_err(path, POSITION, e))?;
    let pos = pos_ds
        .read_f64()
        .map_err(|e| field_err(path, POSITION, e))?;
    let t = match shape[..] {
        [t, c] if c >= 2 => t as usize,
        _ => {
            return Err(field_err(
                path,
                POSITION,
                format!("shape {shape:?}, expected [T, 2 or 3]"),
            ))
        }
    };
    let cols = shape[1] as usize;
    if pos.len() != t * cols {
        return Err(field_err(
            path,
            POSITION,
            format!("{} values for shape {shape:?}", pos.len()),
        ));
    }
    let position: Vec<[f64; 2]> = (0..t).map(|i| [pos[i * cols], pos[i * cols + 1]]).collect();
    let yaw_ds = dataset(YAW)?;
    let yshape = yaw_ds.shape().map_err(|e| field_err(path, YAW, e))?;
    let yaw = yaw_ds.read_f64().map_err(|e| field_err(path, YAW, e))?;
    if yaw.len() != t || !(yshape.len() == 1 || yshape.get(1) == Some(&1)) {
        return Err(field_err(
            path,
            YAW,
            format!("shape {yshape:?}, expected [{t}] or [{t}, 1]"),
        ));
    }
    if let Some(i) = (0..t).find(|&i| {
        !(position[i][0].is_finite() && position[i][1].is_finite() && yaw[i].is_finite())
    }) {
        return Err(field_err(path, POSITION, format!("row {i} is not finite")));
    }
    let images = read_images(path, &f, &dataset(IMAGES)?)?;
    if images.len() != t {
        return Err(field_err(
            path,
            IMAGES,
            format!("{} rows but {POSITION} has {t}", images.len()),
        ));
    }
    Ok(ReconFile {
        images,
        position,
        yaw,
    })
}

fn read_images(
    path: &Path,
    f: &hdf5_pure::File,
    ds: &hdf5_pure::Dataset,
) -> Result<Frames, ConvertError> {
    let err = |m: String| field_err(path, IMAGES, m);
    let shape = ds.shape().map_err(|e| err(e.to_string()))?;
    let dt = ds.datatype().map_err(|e| err(e.to_string()))?;
    let raw = || ds.read_raw().map_err(|e| err(e.to_string()));
    match (&dt, &shape[..]) {
        (Datatype::String { size, .. } | Datatype::Opaque { size, .. }, [t]) => {
            let size = *size as usize;
            let raw = raw()?;
            if size == 0 || raw.len() != size * *t as usize {
                return Err(err(format!(
                    "{} bytes for {t} elements of {size}",
                    raw.len()
                )));
            }
            Ok(Frames::Encoded(
                raw.chunks_exact(size)
                    .map(|row| {
                        let end = row.iter().rposition(|&b| b != 0).map_or(0, |e| e + 1);
                        row[..end].to_vec()
                    })
                    .collect(),
            ))
        }
        (Datatype::VariableLength { base_type, .. }, [t]) if base_type.type_size() == 1 => {
            let sb = f.superblock();
            let heap = GlobalHeap {
                file: f.as_bytes(),
                offset_size: sb.offset_size as usize,
                length_size: sb.length_size as usize,
            };
            let raw = raw()?;
            let elem = 4 + heap.offset_size + 4;
            if raw.len() != elem * *t as usize {
                return Err(err(format!("{} bytes for {t} references", raw.len())));
            }
            raw.chunks_exact(elem)
                .enumerate()
                .map(|(i, r)| heap.object(r).map_err(|m| err(format!("row {i}: {m}"))))
                .collect::<Result<_, _>>()
                .map(Frames::Encoded)
        }
        (Datatype::FixedPoint { size: 1, .. }, [t, h, w, 3]) => {
            let data = raw()?;
            if data.len() as u64 != t * h * w * 3 {
                return Err(err(format!("{} bytes for shape {shape:?}", data.len())));
            }
            Ok(Frames::Rgb {
                width: *w as u32,
                height: *h as u32,
                data,
            })
        }
        _ => Err(err(format!(
            "elements of {dt:?} in shape {shape:?}: expected [T] fixed-length byte strings, \
             opaque elements or variable-length uint8 holding encoded images, or uint8 \
             [T, H, W, 3]"
        ))),
    }
}

/// The objects of HDF5 global heap collections, which hold variable-length data.
struct GlobalHeap<'a> {
    file: &'a [u8],
    offset_size: usize,
    length_size: usize,
}

impl GlobalHeap<'_> {
    fn uint(&self, at: usize, n: usize) -> Result<u64, String> {
        let b = self
            .file
            .get(at..at + n)
            .ok_or_else(|| format!("global heap read at byte {at} past the end of the file"))?;
        Ok(b.iter().rev().fold(0u64, |v, &x| (v << 8) | x as u64))
    }

    /// The bytes a variable-length reference (length, collection address, object index)
    /// points to.
    fn object(&self, reference: &[u8]) -> Result<Vec<u8>, String> {
        let len = u32::from_le_bytes(reference[..4].try_into().expect("4 bytes")) as usize;
        let addr = reference[4..4 + self.offset_size]
            .iter()
            .rev()
            .fold(0u64, |v, &x| (v << 8) | x as u64) as usize;
        let index = u32::from_le_bytes(
            reference[4 + self.offset_size..8 + self.offset_size]
                .try_into()
                .expect("4 bytes"),
        ) as u64;
        if self.file.get(addr..addr.saturating_add(4)) != Some(b"GCOL".as_slice()) {
            return Err(format!("no global heap collection at byte {addr}"));
        }
        let size = self.uint(addr + 8, self.length_size)? as usize;
        let end = addr.saturating_add(size).min(self.file.len());
        let mut at = addr + 8 + self.length_size;
        // Objects: index u16, reference count u16, 4 reserved, size, data padded to 8 bytes.
        while at + 8 + self.length_size <= end {
            let id = self.uint(at, 2)?;
            let size = self.uint(at + 8, self.length_size)? as usize;
            let data = at + 8 + self.length_size;
            if id == 0 {
                break; // free space
            }
            if id == index {
                if len > size || data.saturating_add(len) > self.file.len() {
                    return Err(format!("heap object {index} is shorter than {len} bytes"));
                }
                return Ok(self.file[data..data + len].to_vec());
            }
            at = data.saturating_add(size.div_ceil(8).saturating_mul(8));
        }
        Err(format!(
            "object {index} not in the global heap collection at byte {addr}"
        ))
    }
}

pub fn convert(a: &ReconArgs) -> Result<Summary, ConvertError> {
    let start = Instant::now();
    if !(a.native_rate.is_finite() && a.native_rate > 0.0) {
        return Err(ConvertError::Invalid(format!(
            "--native-rate {} must be > 0",
            a.native_rate
        )));
    }
    let rate_hz = a.out.rate.unwrap_or(a.native_rate);
    if !(rate_hz > 0.0 && rate_hz <= a.native_rate * 1.02) {
        return Err(ConvertError::Invalid(format!(
            "--rate {rate_hz} Hz must be in (0, RECON's native rate {} Hz] (--native-rate)",
            a.native_rate
        )));
    }
    rate::check_reachable(a.native_rate, rate_hz).map_err(ConvertError::Invalid)?;
    let r = a.out.resolve(rate_hz, END_SLACK_S)?;
    output::refuse_existing(&a.out.out, &a.dataset, a.out.force)?;
    let inputs = find_inputs(&a.inputs, &["hdf5", "h5"])?;
    let mut stems = std::collections::BTreeMap::new();
    for p in &inputs {
        if let Some(other) = stems.insert(stem(p), p) {
            return Err(ConvertError::Invalid(format!(
                "{} and {} both give trajectory '{}': convert them into different --out roots",
                other.display(),
                p.display(),
                stem(p)
            )));
        }
    }
    let opts = PlanOptions {
        rate_hz,
        native_hz: a.native_rate,
        max_gap_s: r.max_gap_s,
        filter_backwards: a.filter_backwards,
        min_frames: r.min_frames,
        min_mean_step: SampleConfig::default().min_mean_step,
    };
    let image_opts = a.out.image_options(None, None);
    let staging = Staging::new(&a.out.out, &a.dataset, a.out.force)?;
    let progress = bar(inputs.len() as u64, "converting files", false);
    let (mut drops, mut pieces_all, mut skipped) = (Drops::default(), Vec::new(), Vec::new());
    for path in &inputs {
        match convert_file(path, &staging, &opts, &image_opts) {
            Ok((d, pieces)) => {
                drops.add(&d);
                pieces_all.extend(pieces);
            }
            Err(e) if a.out.skip_bad => skipped.push((path.clone(), e.to_string())),
            Err(e) => return Err(e),
        }
        progress.inc(1);
    }
    progress.finish_and_clear();
    if pieces_all.is_empty() {
        return Err(ConvertError::Invalid(format!(
            "nothing left to write: {drops:?} (min_frames {})",
            r.min_frames
        )));
    }
    finish(
        staging,
        &a.out,
        &a.dataset,
        &r,
        Converted {
            inputs: inputs.len(),
            skipped,
            truncated: Vec::new(),
            native_rate_hz: a.native_rate,
            pieces: pieces_all,
            drops,
        },
        start,
    )
}

type Pieces = Vec<Vec<rate::Frame>>;

/// The trajectory name of a file: its name up to the first dot, as `process_recon.py`.
fn stem(path: &Path) -> String {
    path.file_name()
        .map(|n| {
            n.to_string_lossy()
                .split('.')
                .next()
                .unwrap_or("")
                .to_string()
        })
        .unwrap_or_default()
}

/// One file → its trajectory (or pieces `<name>_<i>` when cut).
fn convert_file(
    path: &Path,
    staging: &Staging,
    opts: &PlanOptions,
    image_opts: &ImageOptions,
) -> Result<(Drops, Pieces), ConvertError> {
    let file = read_file(path)?;
    let stamp = |i: usize| (i as f64 * 1e9 / opts.native_hz).round() as StampNs;
    let images: Vec<(StampNs, usize)> = (0..file.position.len()).map(|i| (stamp(i), i)).collect();
    let odom: Vec<Pose2> = (0..file.position.len())
        .map(|i| Pose2 {
            stamp: stamp(i),
            x: file.position[i][0],
            y: file.position[i][1],
            yaw: file.yaw[i],
        })
        .collect();
    let plan = rate::plan(&images, &odom, opts);
    let stem = stem(path);
    let single = plan.pieces.len() == 1;
    for (k, piece) in plan.pieces.iter().enumerate() {
        let name = if single {
            stem.clone()
        } else {
            format!("{stem}_{k}")
        };
        staging.write_poses(&name, piece)?;
        let dir = staging.traj_dir(&name)?;
        piece.par_iter().enumerate().try_for_each(|(i, f)| {
            let out = dir.join(format!("{i}.jpg"));
            imaging::write_frame(&out, &file.images.msg(f.image), image_opts)
                .map_err(|m| field_err(path, IMAGES, format!("row {}: {m}", f.image)))
        })?;
    }
    Ok((plan.drops, plan.pieces))
}
