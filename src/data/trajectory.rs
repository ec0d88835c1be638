//! One processed trajectory folder: `0.jpg … (T−1).jpg` and `traj_data.pkl` (`position` [T, 2],
//! `yaw` [T] or [T, 1]). Frame i is image `i.<ext>` and pose row i; image names are parsed as
//! numbers, never sorted as strings (where `10.jpg` would come before `2.jpg`).

use std::collections::BTreeMap;
use std::fmt;
use std::ops::Range;
use std::path::{Path, PathBuf};

use serde::Serialize;

use super::pickle::{self, Value};

/// The pose file inside every trajectory folder.
pub const TRAJ_DATA: &str = "traj_data.pkl";
const IMAGE_EXTS: [&str; 3] = ["jpg", "jpeg", "png"];

/// Poses and image locations of one trajectory; frame i ↔ `positions[i]`, `yaws[i]`, image i.
#[derive(Debug, Clone, PartialEq)]
pub struct Trajectory {
    /// Folder name (the name used in `traj_names.txt`).
    pub name: String,
    pub dir: PathBuf,
    /// Odometry-frame positions, metres.
    pub positions: Vec<[f64; 2]>,
    /// Headings, radians.
    pub yaws: Vec<f64>,
    /// Extension shared by all image files (`jpg`, `png`, …), without the dot.
    pub image_ext: String,
}

impl Trajectory {
    pub fn len(&self) -> usize {
        self.positions.len()
    }

    pub fn is_empty(&self) -> bool {
        self.positions.is_empty()
    }

    pub fn image_path(&self, frame: usize) -> PathBuf {
        self.dir.join(format!("{frame}.{}", self.image_ext))
    }

    /// Frames i whose step i−1 → i goes backward (see [`backward_steps`]).
    pub fn backward_steps(&self) -> Vec<usize> {
        backward_steps(&self.positions, &self.yaws)
    }

    /// The trajectory cut at its backward steps (see [`forward_runs`]).
    pub fn forward_runs(&self) -> Vec<Range<usize>> {
        forward_runs(&self.positions, &self.yaws)
    }

    /// Read a folder, checking everything but whether the images decode (that costs a read of
    /// every image; [`check_images`] does it).
    pub fn load(dir: &Path) -> Result<Trajectory, TrajError> {
        let (traj, problems) = inspect(dir);
        match traj {
            Some(t) if problems.is_empty() => Ok(t),
            _ => Err(TrajError { problems }),
        }
    }
}

/// Tolerance (metres) of the backward test, the authors' `is_backwards` eps.
pub const BACKWARD_EPS_M: f64 = 1e-5;

/// Frames i (≥ 1) whose step from i−1 has a forward component, along the heading at i−1,
/// below −1e-5 m. The authors' `is_backwards` also counts steps with a forward component under
/// +1e-5 m, i.e. standing still; that would cut a trajectory at every repeated pose (common at
/// 12 Hz, where poses are held between odometry messages), so standing still is left to the
/// φ guard and `min_mean_step` instead.
pub fn backward_steps(positions: &[[f64; 2]], yaws: &[f64]) -> Vec<usize> {
    (1..positions.len().min(yaws.len()))
        .filter(|&i| {
            let (p, q, y) = (positions[i - 1], positions[i], yaws[i - 1]);
            (q[0] - p[0]) * y.cos() + (q[1] - p[1]) * y.sin() < -BACKWARD_EPS_M
        })
        .collect()
}

/// Maximal runs of frames joined by non-backward steps, in order; they cover every frame once
/// (a backward step i starts a new run at i).
pub fn forward_runs(positions: &[[f64; 2]], yaws: &[f64]) -> Vec<Range<usize>> {
    let n = positions.len();
    if n == 0 {
        return Vec::new();
    }
    let mut runs = Vec::new();
    let mut start = 0;
    for i in backward_steps(positions, yaws) {
        runs.push(start..i);
        start = i;
    }
    runs.push(start..n);
    runs
}

/// Why a trajectory folder is unusable.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ProblemKind {
    MissingPickle,
    CorruptPickle,
    /// Missing key, wrong shape or length in `traj_data.pkl`.
    BadPoses,
    NonFinitePose,
    /// An image file whose name is not a plain frame number, or mixed extensions.
    NonNumericName,
    /// Image numbers that do not run 0, 1, 2, … without gaps.
    GappedNames,
    MissingImage,
    ImageCountMismatch,
    UnreadableImage,
    TooShort,
    /// Mean step below `min_mean_step`: a robot (nearly) standing still, whose φ is noise.
    Stationary,
    /// A dataset of the data config whose data folder is absent (left out, not an error).
    MissingDataset,
    Io,
}

impl ProblemKind {
    pub fn as_str(self) -> &'static str {
        match self {
            ProblemKind::MissingPickle => "missing_pickle",
            ProblemKind::CorruptPickle => "corrupt_pickle",
            ProblemKind::BadPoses => "bad_poses",
            ProblemKind::NonFinitePose => "non_finite_pose",
            ProblemKind::NonNumericName => "non_numeric_name",
            ProblemKind::GappedNames => "gapped_names",
            ProblemKind::MissingImage => "missing_image",
            ProblemKind::ImageCountMismatch => "image_count_mismatch",
            ProblemKind::UnreadableImage => "unreadable_image",
            ProblemKind::TooShort => "too_short",
            ProblemKind::Stationary => "stationary",
            ProblemKind::MissingDataset => "missing_dataset",
            ProblemKind::Io => "io",
        }
    }
}

/// One defect, naming the file (or folder) it is in.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Problem {
    pub kind: ProblemKind,
    pub path: PathBuf,
    pub detail: String,
}

impl Problem {
    pub fn new(kind: ProblemKind, path: impl Into<PathBuf>, detail: impl Into<String>) -> Self {
        Problem {
            kind,
            path: path.into(),
            detail: detail.into(),
        }
    }
}

impl fmt::Display for Problem {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{}: {} ({})",
            self.path.display(),
            self.detail,
            self.kind.as_str()
        )
    }
}

/// All the defects found in one folder.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub struct TrajError {
    pub problems: Vec<Problem>,
}

impl fmt::Display for TrajError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let lines: Vec<String> = self.problems.iter().map(Problem::to_string).collect();
        f.write_str(&lines.join("; "))
    }
}

/// Decode `traj_data.pkl` into positions and yaws, validating shapes and finiteness.
pub fn read_traj_data(path: &Path) -> Result<Poses, Problem> {
    let bytes = std::fs::read(path).map_err(|e| {
        let kind = if e.kind() == std::io::ErrorKind::NotFound {
            ProblemKind::MissingPickle
        } else {
            ProblemKind::Io
        };
        Problem::new(kind, path, format!("cannot read: {e}"))
    })?;
    let value = pickle::loads(&bytes).map_err(|e| {
        Problem::new(
            ProblemKind::CorruptPickle,
            path,
            format!("corrupt pickle {e}"),
        )
    })?;
    poses_from_value(&value).map_err(|(kind, msg)| Problem::new(kind, path, msg))
}

/// Positions `[T][x, y]` and yaws `[T]`.
pub type Poses = (Vec<[f64; 2]>, Vec<f64>);

fn poses_from_value(v: &Value) -> Result<Poses, (ProblemKind, String)> {
    let bad = |m: String| (ProblemKind::BadPoses, m);
    if !matches!(v, Value::Dict(_)) {
        return Err(bad(format!(
            "top-level object is a {}, expected a dict",
            v.type_name()
        )));
    }
    let field = |key: &str| {
        let item = v.get(key).ok_or_else(|| {
            bad(format!(
                "no key '{key}' (keys present: {})",
                v.keys().join(", ")
            ))
        })?;
        item.to_array().ok_or_else(|| {
            bad(format!(
                "'{key}' is a {}, expected a numeric array",
                item.type_name()
            ))
        })
    };
    let pos = field("position")?;
    let yaw = field("yaw")?;
    if pos.shape.len() != 2 || pos.shape[1] != 2 {
        return Err(bad(format!(
            "'position' has shape {:?}, expected [T, 2]",
            pos.shape
        )));
    }
    let t = pos.shape[0];
    let yaw_ok = match yaw.shape.as_slice() {
        [n] => *n == t,
        [n, 1] => *n == t,
        _ => false,
    };
    if !yaw_ok {
        return Err(bad(format!(
            "'yaw' has shape {:?}, expected [{t}] or [{t}, 1] to match 'position' [{t}, 2]",
            yaw.shape
        )));
    }
    let positions: Vec<[f64; 2]> = pos.data.chunks_exact(2).map(|c| [c[0], c[1]]).collect();
    if let Some(i) = positions
        .iter()
        .position(|p| !p[0].is_finite() || !p[1].is_finite())
    {
        return Err((
            ProblemKind::NonFinitePose,
            format!("'position' row {i} is {:?}", positions[i]),
        ));
    }
    if let Some(i) = yaw.data.iter().position(|y| !y.is_finite()) {
        return Err((
            ProblemKind::NonFinitePose,
            format!("'yaw' row {i} is {}", yaw.data[i]),
        ));
    }
    Ok((positions, yaw.data))
}

/// The image files of a folder, by frame number.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ImageListing {
    /// Frame number → file name.
    pub frames: BTreeMap<usize, String>,
    /// Image files whose stem is not a canonical non-negative integer (`a.jpg`, `01.jpg`).
    pub non_numeric: Vec<String>,
    /// Distinct extensions seen (lower case).
    pub extensions: Vec<String>,
    /// Frames with more than one file (`3.jpg` and `3.png`).
    pub duplicates: Vec<usize>,
}

pub fn list_images(dir: &Path) -> std::io::Result<ImageListing> {
    let mut out = ImageListing::default();
    for entry in std::fs::read_dir(dir)? {
        let entry = entry?;
        let name = entry.file_name().to_string_lossy().into_owned();
        let path = Path::new(&name);
        let Some(ext) = path
            .extension()
            .map(|e| e.to_string_lossy().to_ascii_lowercase())
        else {
            continue;
        };
        if !IMAGE_EXTS.contains(&ext.as_str()) {
            continue;
        }
        let stem = path
            .file_stem()
            .map(|s| s.to_string_lossy())
            .unwrap_or_default();
        let canonical = !stem.is_empty()
            && stem.bytes().all(|b| b.is_ascii_digit())
            && (stem == "0" || !stem.starts_with('0'));
        match stem.parse::<usize>() {
            Ok(n) if canonical => {
                if out.frames.insert(n, name.clone()).is_some() {
                    out.duplicates.push(n);
                }
            }
            _ => out.non_numeric.push(name.clone()),
        }
        if !out.extensions.contains(&ext) {
            out.extensions.push(ext);
        }
    }
    out.non_numeric.sort();
    out.extensions.sort();
    Ok(out)
}

/// Read a folder and report every defect found (image decoding excepted); the trajectory is
/// returned whenever the poses and image names are usable, so callers can still look at it.
pub fn inspect(dir: &Path) -> (Option<Trajectory>, Vec<Problem>) {
    let name = dir
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let mut problems = Vec::new();
    let poses = match read_traj_data(&dir.join(TRAJ_DATA)) {
        Ok(p) => Some(p),
        Err(p) => {
            problems.push(p);
            None
        }
    };
    let listing = match list_images(dir) {
        Ok(l) => l,
        Err(e) => {
            problems.push(Problem::new(
                ProblemKind::Io,
                dir,
                format!("cannot list folder: {e}"),
            ));
            return (None, problems);
        }
    };
    problems.extend(listing_problems(
        dir,
        &listing,
        poses.as_ref().map(|p| p.0.len()),
    ));
    let Some((positions, yaws)) = poses else {
        return (None, problems);
    };
    let image_ext = listing
        .frames
        .values()
        .next()
        .map_or("jpg".to_string(), |n| {
            Path::new(n)
                .extension()
                .map(|e| e.to_string_lossy().into_owned())
                .unwrap_or_default()
        });
    let traj = Trajectory {
        name,
        dir: dir.to_owned(),
        positions,
        yaws,
        image_ext,
    };
    (Some(traj), problems)
}

fn listing_problems(dir: &Path, l: &ImageListing, poses: Option<usize>) -> Vec<Problem> {
    let mut out = Vec::new();
    for n in &l.non_numeric {
        out.push(Problem::new(
            ProblemKind::NonNumericName,
            dir.join(n),
            "image name is not a frame number (expected 0.jpg, 1.jpg, …)",
        ));
    }
    if l.extensions.len() > 1 {
        out.push(Problem::new(
            ProblemKind::NonNumericName,
            dir,
            format!("mixed image types: {}", l.extensions.join(", ")),
        ));
    }
    for d in &l.duplicates {
        out.push(Problem::new(
            ProblemKind::NonNumericName,
            dir,
            format!("frame {d} has more than one image file"),
        ));
    }
    let count = l.frames.len();
    if let Some(&last) = l.frames.keys().next_back() {
        if last + 1 != count {
            let absent: Vec<usize> = (0..last).filter(|i| !l.frames.contains_key(i)).collect();
            out.push(Problem::new(
                ProblemKind::GappedNames,
                dir,
                format!(
                    "image numbers 0…{last} have gaps: {} absent",
                    list_some(&absent)
                ),
            ));
        }
    }
    if let Some(t) = poses {
        let missing: Vec<usize> = (0..t).filter(|i| !l.frames.contains_key(i)).collect();
        if !missing.is_empty() {
            out.push(Problem::new(
                ProblemKind::MissingImage,
                dir,
                format!("no image for frame(s) {} of {t}", list_some(&missing)),
            ));
        }
        if count != t {
            out.push(Problem::new(
                ProblemKind::ImageCountMismatch,
                dir,
                format!("{count} images but {t} poses in {TRAJ_DATA}"),
            ));
        }
    }
    out
}

fn list_some(v: &[usize]) -> String {
    let shown: Vec<String> = v.iter().take(8).map(usize::to_string).collect();
    if v.len() > 8 {
        format!("{} … ({} in all)", shown.join(", "), v.len())
    } else {
        shown.join(", ")
    }
}

/// Open every image of a trajectory: its header only, or the whole image when `decode`.
/// Absent files are left to the name checks (they are `missing_image` already).
pub fn check_images(traj: &Trajectory, decode: bool) -> Vec<Problem> {
    (0..traj.len())
        .filter_map(|i| {
            let path = traj.image_path(i);
            if !path.is_file() {
                return None;
            }
            let result = image::ImageReader::open(&path)
                .and_then(|r| r.with_guessed_format())
                .map_err(|e| e.to_string())
                .and_then(|r| {
                    if decode {
                        r.decode().map(|_| ()).map_err(|e| e.to_string())
                    } else {
                        r.into_dimensions().map(|_| ()).map_err(|e| e.to_string())
                    }
                });
            result.err().map(|e| {
                Problem::new(
                    ProblemKind::UnreadableImage,
                    path,
                    format!("unreadable image: {e}"),
                )
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn numeric_names_in_numeric_order() {
        let dir = tempfile::tempdir().unwrap();
        for n in [
            "0.jpg", "1.jpg", "2.jpg", "10.jpg", "11.jpg", "3.jpg", "07.jpg", "x.png", "a.txt",
        ] {
            std::fs::write(dir.path().join(n), b"").unwrap();
        }
        let l = list_images(dir.path()).unwrap();
        assert_eq!(
            l.frames.keys().copied().collect::<Vec<_>>(),
            vec![0, 1, 2, 3, 10, 11]
        );
        assert_eq!(
            l.non_numeric,
            vec!["07.jpg".to_string(), "x.png".to_string()]
        );
        assert_eq!(l.extensions, vec!["jpg".to_string(), "png".to_string()]);
        let p = listing_problems(dir.path(), &l, Some(6));
        let kinds: Vec<ProblemKind> = p.iter().map(|p| p.kind).collect();
        assert!(kinds.contains(&ProblemKind::GappedNames), "{p:?}");
        assert!(kinds.contains(&ProblemKind::MissingImage), "{p:?}");
        assert!(!kinds.contains(&ProblemKind::ImageCountMismatch), "{p:?}");
    }

    #[test]
    fn backward_steps_cut_runs_but_standing_still_does_not() {
        use std::f64::consts::PI;
        // Facing +x: forward 0→1→2, standing still 2→3, back 3→4 (cut), forward 4→5, sideways
        // 5→6 (forward component 0: no cut); then facing −x: 6→7 moves −x (forward), 7→8
        // moves +x (backward: cut).
        let p = [
            [0.0, 0.0],
            [1.0, 0.0],
            [2.0, 0.0],
            [2.0, 0.0],
            [1.5, 0.0],
            [2.5, 0.0],
            [2.5, 1.0],
            [2.0, 1.0],
            [2.5, 1.0],
        ];
        let y = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, PI, PI, PI];
        assert_eq!(backward_steps(&p, &y), vec![4, 8]);
        assert_eq!(forward_runs(&p, &y), vec![0..4, 4..8, 8..9]);
        assert!(forward_runs(&[], &[]).is_empty());
    }

    #[test]
    fn poses_accept_lists_and_reject_ragged() {
        let list = |v: Vec<Value>| Value::List(v);
        let row = |a: f64, b: f64| list(vec![Value::Float(a), Value::Float(b)]);
        let dict = Value::Dict(vec![
            (
                Value::Str("position".into()),
                list(vec![row(0.0, 1.0), row(2.0, 3.0)]),
            ),
            (
                Value::Str("yaw".into()),
                list(vec![Value::Float(0.5), Value::Int(1)]),
            ),
        ]);
        let (p, y) = poses_from_value(&dict).unwrap();
        assert_eq!(p, vec![[0.0, 1.0], [2.0, 3.0]]);
        assert_eq!(y, vec![0.5, 1.0]);
        let ragged = Value::Dict(vec![
            (
                Value::Str("position".into()),
                list(vec![row(0.0, 1.0), list(vec![Value::Float(2.0)])]),
            ),
            (
                Value::Str("yaw".into()),
                list(vec![Value::Float(0.5), Value::Int(1)]),
            ),
        ]);
        let (kind, msg) = poses_from_value(&ragged).unwrap_err();
        assert_eq!(kind, ProblemKind::BadPoses);
        assert!(msg.contains("position"), "{msg}");
    }
}
