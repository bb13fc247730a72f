//! From photos or a video to a scene folder `ngp train` reads, and a check
//! of the capture that says why one fails.
//!
//! [`process`] takes a folder of photos or a video file (frames picked by
//! [`video`]), runs COLMAP's feature extraction, matching and mapper (its
//! output to `SCENE/colmap.log`), keeps the largest model as
//! `SCENE/sparse/0` beside `SCENE/images` (and `images_2/4/8`), and writes
//! the [`CaptureReport`] to `SCENE/capture.json`. It works in a hidden
//! folder beside SCENE and renames it at the end, so a failure or a stop
//! leaves no half-written scene. [`check`] builds the report of a scene, a
//! photo folder or a video; [`compare_poses`] aligns a scene's cameras to
//! known ones.

pub mod align;
mod colmap;
pub mod database;
pub mod photos;
pub mod quality;
pub mod report;
pub mod video;

use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;
use std::time::Instant;

use ngp_core::nerf::colmap::{self as colmap_model, Model};
use ngp_core::nerf::scene::{Scene, SceneFormat, is_photo};
use serde::Serialize;

pub use colmap::INSTALL_HINT;
pub use report::{CaptureReport, ImageRow, Warning, WarningKind};

use photos::Photo;

/// Frames taken from a video unless `--frames` says otherwise.
pub const DEFAULT_FRAMES: usize = 150;
/// Photos up to this many are matched exhaustively by default; more, sequentially.
pub const EXHAUSTIVE_UP_TO: usize = 250;
/// Images per block of COLMAP's exhaustive matcher (its progress unit).
const MATCH_BLOCK: usize = 10;
/// COLMAP's camera model for photos by default (instant-ngp's colmap2nerf
/// and nerfstudio's): two focal lengths, principal point, k1, k2, p1, p2.
pub const PHOTO_CAMERA_MODEL: &str = "OPENCV";
/// COLMAP's camera model for video frames by default: one focal length,
/// principal point, k1 and k2. Frames carry no EXIF focal length, and two
/// free focal lengths drift on orbit-like paths (fx 129 / fy 65 px for a
/// true 309 px on the closed-loop test's orbit; RADIAL found 303 px).
pub const VIDEO_CAMERA_MODEL: &str = "RADIAL";
/// The camera models `--camera-model` takes (those `ngp train` reads).
pub const CAMERA_MODELS: [&str; 6] =
    ["SIMPLE_PINHOLE", "PINHOLE", "SIMPLE_RADIAL", "RADIAL", "OPENCV", "OPENCV_FISHEYE"];
/// The report's file in a processed scene.
pub const REPORT_FILE: &str = "capture.json";
/// COLMAP's log in a processed scene.
pub const LOG_FILE: &str = "colmap.log";
/// COLMAP's database in a processed scene.
pub const DATABASE_FILE: &str = "database.db";

/// How COLMAP pairs images for matching.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Matcher {
    /// Every pair (small photo sets).
    Exhaustive,
    /// Each image with its neighbours in name order (video frames).
    Sequential,
}

impl Matcher {
    /// Its name, as `--matcher` takes it.
    pub fn label(self) -> &'static str {
        match self {
            Self::Exhaustive => "exhaustive",
            Self::Sequential => "sequential",
        }
    }

    /// Parses `exhaustive` or `sequential`.
    pub fn parse(s: &str) -> Result<Self, String> {
        match s {
            "exhaustive" => Ok(Self::Exhaustive),
            "sequential" => Ok(Self::Sequential),
            _ => Err(format!("unknown matcher {s:?} (exhaustive, sequential)")),
        }
    }
}

/// A stage of [`process`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Stage {
    /// Picking frames from the video.
    Frames,
    /// Reading, downscaling and measuring the photos.
    Photos,
    /// COLMAP's SIFT feature extraction.
    Features,
    /// COLMAP's feature matching.
    Matching,
    /// COLMAP's incremental mapper.
    Mapping,
    /// Writing `images_2/4/8`.
    Downscale,
}

impl Stage {
    /// A short name for progress lines.
    pub fn label(self) -> &'static str {
        match self {
            Stage::Frames => "frames",
            Stage::Photos => "photos",
            Stage::Features => "features",
            Stage::Matching => "matching",
            Stage::Mapping => "mapping",
            Stage::Downscale => "downscale",
        }
    }
}

/// What [`process`] reports while it works.
#[derive(Clone, Debug, PartialEq)]
pub enum Event {
    /// `done` of `total` work items of `stage` (images, blocks, frames).
    Progress {
        /// The stage.
        stage: Stage,
        /// Items done.
        done: u64,
        /// Items in all.
        total: u64,
    },
    /// A stage ended after `seconds`.
    Finished {
        /// The stage.
        stage: Stage,
        /// Its wall-clock time.
        seconds: f64,
    },
    /// Something worth a line (the matcher chosen, models made).
    Note(String),
}

/// Why a capture could not be processed or checked.
#[derive(Debug, thiserror::Error)]
pub enum CaptureError {
    /// The input is not a usable folder of photos or video.
    #[error("{}: {reason}", path.display())]
    Input {
        /// The input.
        path: PathBuf,
        /// What is wrong with it.
        reason: String,
    },
    /// A photo or video that does not decode.
    #[error("{}: cannot be read: {reason}", path.display())]
    Unreadable {
        /// The file.
        path: PathBuf,
        /// The decoder's message.
        reason: String,
    },
    /// No COLMAP to run.
    #[error("COLMAP not found ({}: {why}): {INSTALL_HINT}", bin.display())]
    ColmapMissing {
        /// The binary tried.
        bin: PathBuf,
        /// Why it did not run.
        why: String,
    },
    /// No ffmpeg to decode a video.
    #[error("a video needs ffmpeg ({why}): {}", video::FFMPEG_HINT)]
    FfmpegMissing {
        /// Why it did not run.
        why: String,
    },
    /// A video without decodable frames.
    #[error("{}: no video frames ({why})", path.display())]
    NoFrames {
        /// The video.
        path: PathBuf,
        /// ffmpeg's last word.
        why: String,
    },
    /// A COLMAP stage that failed.
    #[error("COLMAP's {} stage failed ({status}); its last lines:\n{tail}", stage.label())]
    Colmap {
        /// The stage.
        stage: Stage,
        /// Its exit status.
        status: String,
        /// The end of its log.
        tail: String,
    },
    /// COLMAP registered fewer than half of the photos.
    #[error("COLMAP registered {} of {} photos (fewer than half): the capture check says why", report.registered, report.total)]
    TooFewRegistered {
        /// The capture check (its table says which photos and why).
        report: Box<CaptureReport>,
    },
    /// The output exists.
    #[error("{}: exists and is not empty; choose another --out or remove it", path.display())]
    Exists {
        /// The output folder.
        path: PathBuf,
    },
    /// Stopped by the caller (Ctrl-C).
    #[error("interrupted; nothing was written")]
    Interrupted,
    /// A file that could not be written or read.
    #[error("{}: {reason}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The system's message.
        reason: String,
    },
    /// A COLMAP model or scene that does not load.
    #[error(transparent)]
    Scene(#[from] ngp_core::NgpError),
}

/// What `ngp process` is asked to do.
#[derive(Clone, Debug)]
pub struct ProcessOptions {
    /// A folder of photos or a video file.
    pub input: PathBuf,
    /// The scene folder to write (must not exist, or be empty).
    pub out: PathBuf,
    /// Frames to keep from a video.
    pub frames: usize,
    /// Downscale images whose longer side is larger than this.
    pub max_size: Option<u32>,
    /// The COLMAP binary (else `colmap` on PATH).
    pub colmap: Option<PathBuf>,
    /// The matcher (else exhaustive for up to [`EXHAUSTIVE_UP_TO`] photos,
    /// sequential for more and for video frames).
    pub matcher: Option<Matcher>,
    /// Also write `images_F/` for F = 2, 4, 8 up to this.
    pub downscale: u32,
    /// COLMAP's camera model, one of [`CAMERA_MODELS`] (else
    /// [`PHOTO_CAMERA_MODEL`] for photos, [`VIDEO_CAMERA_MODEL`] for video).
    pub camera_model: Option<String>,
}

impl ProcessOptions {
    /// Defaults for `input` and `out`.
    pub fn new(input: PathBuf, out: PathBuf) -> Self {
        Self {
            input,
            out,
            frames: DEFAULT_FRAMES,
            max_size: None,
            colmap: None,
            matcher: None,
            downscale: 1,
            camera_model: None,
        }
    }
}

/// A processed scene.
#[derive(Clone, Debug, Serialize)]
pub struct Processed {
    /// The scene folder written.
    pub scene: PathBuf,
    /// The matcher used.
    pub matcher: Matcher,
    /// Whether COLMAP's SIFT ran on the GPU.
    pub gpu_sift: bool,
    /// Each stage's wall-clock time, in order.
    pub stage_seconds: Vec<(Stage, f64)>,
    /// The capture check.
    pub report: CaptureReport,
}

/// The input of [`process`] or [`check`].
enum Input {
    Photos(Vec<PathBuf>),
    Video(PathBuf),
}

fn classify(input: &Path) -> Result<Input, CaptureError> {
    let bad = |reason: &str| CaptureError::Input { path: input.to_path_buf(), reason: reason.into() };
    if input.is_dir() {
        Ok(Input::Photos(photos::list(input)?))
    } else if !input.exists() {
        Err(bad("does not exist"))
    } else if is_photo(input) {
        Err(bad("is one photo; give a folder of photos (at least 3) or a video"))
    } else {
        Ok(Input::Video(input.to_path_buf()))
    }
}

/// A hidden work folder beside the output, removed unless renamed into place.
struct WorkDir {
    path: PathBuf,
    kept: bool,
}

impl WorkDir {
    fn beside(out: &Path) -> Result<Self, CaptureError> {
        let parent = out.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
        let name = out.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_else(|| "scene".into());
        let prefix = format!(".{name}.partial-");
        remove_stale(parent, &prefix);
        let path = parent.join(format!("{prefix}{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&path);
        std::fs::create_dir_all(path.join("images"))
            .map_err(|e| CaptureError::Io { path: path.clone(), reason: e.to_string() })?;
        Ok(Self { path, kept: false })
    }

    fn rename_to(mut self, out: &Path) -> Result<(), CaptureError> {
        if out.is_dir() {
            // Empty (checked at the start).
            let _ = std::fs::remove_dir(out);
        }
        std::fs::rename(&self.path, out)
            .map_err(|e| CaptureError::Io { path: out.to_path_buf(), reason: e.to_string() })?;
        self.kept = true;
        Ok(())
    }
}

/// Removes work folders `PREFIX<pid>` in `parent` left by runs that were
/// killed (their process is gone; Linux's /proc tells).
fn remove_stale(parent: &Path, prefix: &str) {
    let proc = Path::new("/proc");
    let Ok(rd) = std::fs::read_dir(parent) else { return };
    if !proc.is_dir() {
        return;
    }
    for e in rd.filter_map(|e| e.ok()) {
        let name = e.file_name().to_string_lossy().into_owned();
        let pid = name.strip_prefix(prefix).and_then(|p| p.parse::<u32>().ok());
        if pid.is_some_and(|p| !proc.join(p.to_string()).exists()) {
            let _ = std::fs::remove_dir_all(e.path());
        }
    }
}

impl Drop for WorkDir {
    fn drop(&mut self) {
        if !self.kept {
            let _ = std::fs::remove_dir_all(&self.path);
        }
    }
}

fn io_err(path: &Path) -> impl Fn(std::io::Error) -> CaptureError + '_ {
    move |e| CaptureError::Io { path: path.to_path_buf(), reason: e.to_string() }
}

/// Makes a scene folder from photos or a video (see the module docs);
/// `stop` ends it early with nothing written.
pub fn process(
    o: &ProcessOptions,
    stop: Option<&AtomicBool>,
    on: &mut dyn FnMut(Event),
) -> Result<Processed, CaptureError> {
    if ![1, 2, 4, 8].contains(&o.downscale) {
        return Err(CaptureError::Input {
            path: o.out.clone(),
            reason: format!("--downscale must be 1, 2, 4 or 8, got {}", o.downscale),
        });
    }
    if let Some(m) = o.camera_model.as_deref().filter(|m| !CAMERA_MODELS.contains(m)) {
        let reason = format!("--camera-model {m:?} is not one of {}", CAMERA_MODELS.join(", "));
        return Err(CaptureError::Input { path: o.input.clone(), reason });
    }
    if o.out.exists() && std::fs::read_dir(&o.out).map_or(true, |mut d| d.next().is_some()) {
        return Err(CaptureError::Exists { path: o.out.clone() });
    }
    let input = classify(&o.input)?;
    let colmap = colmap::Colmap::find(o.colmap.as_deref())?;
    let work = WorkDir::beside(&o.out)?;
    let res = run_stages(o, &input, &colmap, &work.path, stop, on);
    if let Err(e) = &res {
        // COLMAP's log outlives a failed run, beside where the scene would be.
        let log = work.path.join(LOG_FILE);
        if log.exists() && !matches!(e, CaptureError::Interrupted) {
            let kept =
                o.out.with_file_name(format!("{}.colmap.log", o.out.file_name().unwrap_or_default().to_string_lossy()));
            if std::fs::copy(&log, &kept).is_ok() {
                on(Event::Note(format!("COLMAP's log is in {}", kept.display())));
            }
        }
    }
    let mut p = res?;
    work.rename_to(&o.out)?;
    p.scene = o.out.clone();
    Ok(p)
}

/// Times `f` as `stage`.
fn timed<T>(
    stage: Stage,
    times: &mut Vec<(Stage, f64)>,
    on: &mut dyn FnMut(Event),
    f: impl FnOnce(&mut dyn FnMut(Event)) -> Result<T, CaptureError>,
) -> Result<T, CaptureError> {
    let t = Instant::now();
    let r = f(on)?;
    let seconds = t.elapsed().as_secs_f64();
    times.push((stage, seconds));
    on(Event::Finished { stage, seconds });
    Ok(r)
}

fn run_stages(
    o: &ProcessOptions,
    input: &Input,
    colmap: &colmap::Colmap,
    work: &Path,
    stop: Option<&AtomicBool>,
    on: &mut dyn FnMut(Event),
) -> Result<Processed, CaptureError> {
    let images = work.join("images");
    let mut times = Vec::new();
    let photos = match input {
        Input::Photos(paths) => {
            timed(Stage::Photos, &mut times, on, |on| photos::import(paths, &images, o.max_size, stop, on))?
        }
        Input::Video(v) => {
            timed(Stage::Frames, &mut times, on, |on| video::extract(v, Some(&images), o.frames, o.max_size, stop, on))?
        }
    };
    if photos.len() < photos::MIN_PHOTOS {
        return Err(CaptureError::Input {
            path: o.input.clone(),
            reason: format!("{} frame(s): a reconstruction needs at least {}", photos.len(), photos::MIN_PHOTOS),
        });
    }
    let matcher = o.matcher.unwrap_or(match input {
        Input::Video(_) => Matcher::Sequential,
        Input::Photos(p) if p.len() > EXHAUSTIVE_UP_TO => Matcher::Sequential,
        Input::Photos(_) => Matcher::Exhaustive,
    });
    let sift = if colmap.cuda { "GPU" } else { "CPU" };
    let (db, log) = (work.join(DATABASE_FILE), work.join(LOG_FILE));
    let s = |p: &Path| p.display().to_string();
    let gpu = (colmap.cuda as u8).to_string();
    let single = photos.iter().all(|p| p.size == photos[0].size);
    let n = photos.len() as u64;
    let run =
        |stage, args: Vec<String>, total, on: &mut dyn FnMut(Event)| colmap.run(stage, &args, &log, total, stop, on);
    let a = |v: &[&str]| v.iter().map(|x| x.to_string()).collect::<Vec<_>>();
    let default_model = if matches!(input, Input::Video(_)) { VIDEO_CAMERA_MODEL } else { PHOTO_CAMERA_MODEL };
    let camera = o.camera_model.as_deref().unwrap_or(default_model);
    let n_images = photos.len();
    on(Event::Note(format!("{n_images} images; {camera} camera; {} matching; SIFT on the {sift}", matcher.label())));
    let mut args = a(&["feature_extractor", "--database_path", &s(&db), "--image_path", &s(&images)]);
    args.extend(a(&[
        "--ImageReader.camera_model",
        camera,
        "--ImageReader.single_camera",
        if single { "1" } else { "0" },
    ]));
    args.extend(a(&["--SiftExtraction.use_gpu", &gpu]));
    timed(Stage::Features, &mut times, on, |on| run(Stage::Features, args, n, on))?;
    let (args, total) = match matcher {
        Matcher::Exhaustive => {
            let blocks = photos.len().div_ceil(MATCH_BLOCK) as u64;
            let b = MATCH_BLOCK.to_string();
            (
                a(&[
                    "exhaustive_matcher",
                    "--database_path",
                    &s(&db),
                    "--SiftMatching.use_gpu",
                    &gpu,
                    "--ExhaustiveMatching.block_size",
                    &b,
                ]),
                blocks * blocks,
            )
        }
        Matcher::Sequential => {
            (a(&["sequential_matcher", "--database_path", &s(&db), "--SiftMatching.use_gpu", &gpu]), n)
        }
    };
    timed(Stage::Matching, &mut times, on, |on| run(Stage::Matching, args, total, on))?;
    let all = work.join("sparse_all");
    std::fs::create_dir_all(&all).map_err(io_err(&all))?;
    let args = a(&[
        "mapper",
        "--database_path",
        &s(&db),
        "--image_path",
        &s(&images),
        "--output_path",
        &s(&all),
        "--Mapper.ba_global_function_tolerance",
        "0.000001",
    ]);
    // The mapper exits non-zero when no image pair matches: that is no model,
    // which the capture check explains, not a crash to show.
    match timed(Stage::Mapping, &mut times, on, |on| run(Stage::Mapping, args, n, on)) {
        Err(CaptureError::Colmap { tail, status, .. }) => {
            let last = tail.lines().last().unwrap_or("").to_string();
            on(Event::Note(format!("COLMAP's mapper made no model ({status}: {last})")));
        }
        r => r?,
    }
    let (model, models) = keep_largest(&all, &work.join(colmap_model::MODEL_DIRS[0]))?;
    if models > 1 {
        on(Event::Note(format!(
            "COLMAP made {models} separate models; kept the largest ({} images)",
            model.as_ref().map_or(0, |m| m.images.len())
        )));
    }
    let features = database::read(&db).map_err(|reason| CaptureError::Io { path: db.clone(), reason })?;
    let rows = photos.iter().map(|p| (p.name.clone(), p.quality, p.source_frame)).collect();
    // No model: every photo unregistered.
    let none = Model::default();
    let kept = model.as_ref().unwrap_or(&none);
    let report = CaptureReport::build(report::Inputs {
        photos: rows,
        features: Some(&features),
        model: Some(kept),
        models: Some(models),
    });
    if report.too_few_registered() || model.is_none() {
        return Err(CaptureError::TooFewRegistered { report: Box::new(report) });
    }
    if o.downscale > 1 {
        timed(Stage::Downscale, &mut times, on, |on| photos::write_downscales(work, &photos, o.downscale, on))?;
    }
    let p = Processed { scene: work.to_path_buf(), matcher, gpu_sift: colmap.cuda, stage_seconds: times, report };
    let json = serde_json::to_vec_pretty(&p).expect("serialisable");
    std::fs::write(work.join(REPORT_FILE), json).map_err(io_err(&work.join(REPORT_FILE)))?;
    Ok(p)
}

/// Moves the mapper's largest model (most images) to `dst`; the model (if
/// any) and how many the mapper made.
fn keep_largest(all: &Path, dst: &Path) -> Result<(Option<Model>, usize), CaptureError> {
    let mut models: Vec<(PathBuf, Model)> = std::fs::read_dir(all)
        .map_err(io_err(all))?
        .filter_map(|e| e.ok())
        .map(|e| e.path())
        .filter(|p| p.join("images.bin").is_file())
        .filter_map(|p| colmap_model::read_model(&p).ok().map(|m| (p, m)))
        .collect();
    let n = models.len();
    models.sort_by_key(|(_, m)| std::cmp::Reverse(m.images.len()));
    let Some((src, model)) = models.into_iter().next() else { return Ok((None, 0)) };
    if let Some(parent) = dst.parent() {
        std::fs::create_dir_all(parent).map_err(io_err(parent))?;
    }
    std::fs::rename(&src, dst).map_err(io_err(dst))?;
    let _ = std::fs::remove_dir_all(all);
    Ok((Some(model), n))
}

/// The capture check of `input`: a scene folder with a COLMAP model (its
/// images, `database.db` and `capture.json` where present), a folder of
/// photos (sharpness and exposure only) or a video (its picked frames).
pub fn check(input: &Path, frames: usize) -> Result<CaptureReport, CaptureError> {
    let rows = |p: Vec<Photo>| p.into_iter().map(|p| (p.name, p.quality, p.source_frame)).collect::<Vec<_>>();
    if input.is_file() {
        let Input::Video(v) = classify(input)? else { unreachable!("a file is a video or refused") };
        let photos = video::extract(&v, None, frames, None, None, &mut |_| {})?;
        return Ok(CaptureReport::build(report::Inputs {
            photos: rows(photos),
            features: None,
            model: None,
            models: None,
        }));
    }
    let Some(mdir) = colmap_model::model_dir(input) else {
        let Input::Photos(paths) = classify(input)? else { unreachable!("a folder") };
        let photos = paths
            .iter()
            .map(|p| {
                let rgb = photos::decode(p)?;
                Ok((p.file_name().unwrap_or_default().to_string_lossy().into_owned(), quality::of_image(&rgb), None))
            })
            .collect::<Result<Vec<_>, CaptureError>>()?;
        return Ok(CaptureReport::build(report::Inputs { photos, features: None, model: None, models: None }));
    };
    let model = colmap_model::read_model(&mdir)?;
    let mut photos = rows(photos::measure_folder(&input.join("images"))?);
    let frames = source_frames(input);
    for p in &mut photos {
        p.2 = frames.iter().find(|(n, _)| *n == p.0).map(|f| f.1);
    }
    let db = input.join(DATABASE_FILE);
    let features = db
        .is_file()
        .then(|| database::read(&db))
        .transpose()
        .map_err(|reason| CaptureError::Io { path: db.clone(), reason })?;
    Ok(CaptureReport::build(report::Inputs { photos, features: features.as_ref(), model: Some(&model), models: None }))
}

/// The video frame of each image, from a processed scene's `capture.json`.
fn source_frames(scene: &Path) -> Vec<(String, u64)> {
    let Ok(text) = std::fs::read_to_string(scene.join(REPORT_FILE)) else { return Vec::new() };
    let Ok(v) = serde_json::from_str::<serde_json::Value>(&text) else { return Vec::new() };
    let images = v.pointer("/report/images").and_then(|i| i.as_array()).cloned().unwrap_or_default();
    images
        .iter()
        .filter_map(|i| Some((i.get("name")?.as_str()?.to_string(), i.get("source_frame")?.as_u64()?)))
        .collect()
}

/// A scene's cameras against known ones.
#[derive(Clone, Debug, Serialize)]
pub struct PoseComparison {
    /// Cameras found on both sides.
    pub matched: usize,
    /// The scene's images with no reference camera.
    pub unmatched: Vec<String>,
    /// The errors after a similarity alignment.
    pub errors: align::Comparison,
}

/// Aligns the COLMAP model of `scene` to the cameras of `reference` (a
/// transforms file or a scene folder) and measures each camera's error.
/// Images match reference frames by file stem, or, for frames taken from
/// a video, by the frame's index in the reference's frame order.
pub fn compare_poses(scene: &Path, reference: &Path) -> Result<PoseComparison, CaptureError> {
    let mdir = colmap_model::model_dir(scene).ok_or_else(|| CaptureError::Input {
        path: scene.to_path_buf(),
        reason: "no COLMAP model in sparse/0/ or sparse/".into(),
    })?;
    let model = colmap_model::read_model(&mdir)?;
    let refs = reference_frames(reference)?;
    let frames = source_frames(scene);
    let stem = |s: &str| Path::new(s).file_stem().map(|x| x.to_string_lossy().into_owned()).unwrap_or_default();
    let (mut rec, mut truth, mut unmatched) = (Vec::new(), Vec::new(), Vec::new());
    for im in &model.images {
        let by_frame = frames.iter().find(|f| f.0 == im.name).and_then(|f| refs.get(f.1 as usize));
        let found = by_frame.or_else(|| refs.iter().find(|(n, _)| stem(n) == stem(&im.name)));
        let Some((_, pose)) = found else {
            unmatched.push(im.name.clone());
            continue;
        };
        let r = colmap_model::model::quat_to_rotation(im.qvec)
            .map_err(|m| CaptureError::Input { path: mdir.clone(), reason: format!("image {}: {m}", im.name) })?;
        let (rotation, centre) = colmap_model::normalize::c2w_opengl(&r, im.tvec);
        rec.push(align::Pose { rotation, centre });
        truth.push(pose.clone());
    }
    let errors = align::compare(&rec, &truth).ok_or_else(|| CaptureError::Input {
        path: reference.to_path_buf(),
        reason: format!(
            "only {} of the scene's cameras match its frames (by file stem or video frame); 3 are needed",
            rec.len()
        ),
    })?;
    Ok(PoseComparison { matched: rec.len(), unmatched, errors })
}

/// The reference's frames in file order: each one's image path and pose
/// (OpenGL camera axes, as the scene loaders give them).
fn reference_frames(reference: &Path) -> Result<Vec<(String, align::Pose)>, CaptureError> {
    let scene = if reference.is_dir() {
        let format = ngp_core::nerf::scene::detect(reference)?;
        let file = ngp_core::nerf::scene::transforms_path(reference, format, "train");
        match format {
            SceneFormat::Colmap => colmap_model::load_cameras(reference, &Default::default())?.0,
            _ => Scene::load_cameras_only(&file, format)?,
        }
    } else {
        let format = if reference.file_name().is_some_and(|n| n == "transforms.json") {
            SceneFormat::InstantNgp
        } else {
            SceneFormat::Synthetic
        };
        Scene::load_cameras_only(reference, format)?
    };
    Ok(scene
        .frames
        .iter()
        .map(|f| {
            let m = f.c2w.map(|r| r.map(f64::from));
            let pose = align::Pose {
                rotation: [0, 1, 2].map(|i| [m[i][0], m[i][1], m[i][2]]),
                centre: [m[0][3], m[1][3], m[2][3]],
            };
            (f.name.clone(), pose)
        })
        .collect())
}
