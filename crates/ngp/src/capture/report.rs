//! The capture check: per image its sharpness, exposure, registration,
//! features, matches and reprojection error; for the capture its
//! registered count, mean reprojection error, the cameras' angular
//! coverage around their common focus and the sparse points; and warnings
//! that say what to do.

use std::collections::{HashMap, HashSet};

use ngp_core::nerf::colmap::Model;
use ngp_core::nerf::colmap::model::quat_to_rotation;
use ngp_core::nerf::colmap::normalize::{Mat3, c2w_opengl, common_focus};
use serde::Serialize;

use super::database::Features;
use super::quality::Quality;

/// A photo scores as blurred below this fraction of the capture's median
/// blur score.
pub const BLURRED_FRACTION: f32 = 0.35;
/// Mean luma outside this range is badly exposed.
pub const EXPOSURE_RANGE: (f32, f32) = (0.12, 0.88);
/// More clipped pixels than this fraction is badly exposed.
pub const MAX_CLIPPED: f32 = 0.25;
/// Fewer keypoints than this is too little texture.
pub const MIN_FEATURES: u32 = 300;
/// A mean reprojection error above this (pixels) is worth a warning.
pub const MAX_REPROJECTION_PX: f64 = 1.5;
/// Cameras spanning less than this angle around their focus see too little.
pub const MIN_COVERAGE_DEG: f64 = 45.0;
/// Names listed in one warning before "and N more".
const LISTED: usize = 8;

/// One image of the capture.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ImageRow {
    /// The file name in the images folder.
    pub name: String,
    /// For frames taken from a video: the frame's index in the video.
    pub source_frame: Option<u64>,
    /// Sharpness and exposure.
    #[serde(flatten)]
    pub quality: Quality,
    /// Whether the kept COLMAP model has a pose for it.
    pub registered: bool,
    /// Its SIFT keypoints (from COLMAP's database).
    pub features: Option<u32>,
    /// Its geometrically verified matches, summed over the images it pairs with.
    pub matches: Option<u32>,
    /// The 3D points it observes.
    pub points: Option<u32>,
    /// Mean reprojection error of the points it observes, pixels.
    pub reprojection_px: Option<f64>,
}

/// The cameras' spread around the point they look at.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Coverage {
    /// The point closest to all optical axes, in the model's frame.
    pub focus: [f64; 3],
    /// The largest angle between two cameras as seen from the focus, degrees.
    pub max_angle_deg: f64,
    /// The azimuth range around the cameras' mean up direction (360 for a
    /// full circle), degrees.
    pub azimuth_deg: f64,
    /// The lowest and highest elevation above the focus, degrees.
    pub elevation_deg: [f64; 2],
}

/// What a warning is about.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum WarningKind {
    /// Photos much blurrier than the rest.
    Blurred,
    /// Photos too dark, too bright or clipped.
    Exposure,
    /// Photos with few features.
    LowTexture,
    /// Photos COLMAP could not place.
    Unregistered,
    /// Groups of photos that share too few matches with each other.
    Disconnected,
    /// A high mean reprojection error.
    Reprojection,
    /// Cameras that see the subject from a narrow range.
    NarrowCoverage,
    /// Fewer than half of the photos registered.
    FewRegistered,
}

/// One thing wrong with the capture, and what to do about it.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Warning {
    /// What it is about.
    pub kind: WarningKind,
    /// The images it names (empty for the capture as a whole).
    pub images: Vec<String>,
    /// The finding and what to do, one line.
    pub message: String,
}

/// The capture check's findings.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct CaptureReport {
    /// One row per photo, in name order.
    pub images: Vec<ImageRow>,
    /// Photos with a pose in the kept model.
    pub registered: usize,
    /// Photos in all.
    pub total: usize,
    /// Mean reprojection error over all observations, pixels.
    pub mean_reprojection_px: Option<f64>,
    /// Sparse 3D points in the kept model.
    pub points: usize,
    /// How widely the registered cameras surround their focus.
    pub coverage: Option<Coverage>,
    /// Groups of photos connected by verified matches (more than one means
    /// some photos share too little with the rest), largest first.
    pub groups: Vec<Vec<String>>,
    /// Models COLMAP's mapper made (the largest is kept).
    pub models: Option<usize>,
    /// What to do about the capture.
    pub warnings: Vec<Warning>,
}

/// What the report is built from.
pub struct Inputs<'a> {
    /// Each photo's name, quality and source frame, in name order.
    pub photos: Vec<(String, Quality, Option<u64>)>,
    /// COLMAP's database, when there is one.
    pub features: Option<&'a Features>,
    /// The kept model, when there is one.
    pub model: Option<&'a Model>,
    /// How many models the mapper made.
    pub models: Option<usize>,
}

impl CaptureReport {
    /// Builds the report and its warnings.
    pub fn build(inputs: Inputs) -> Self {
        let registered_names: HashSet<&str> =
            inputs.model.map(|m| m.images.iter().map(|i| i.name.as_str()).collect()).unwrap_or_default();
        let per_image = inputs.model.map(observations).unwrap_or_default();
        let images: Vec<ImageRow> = inputs
            .photos
            .iter()
            .map(|(name, quality, source_frame)| {
                let obs = per_image.get(name.as_str());
                ImageRow {
                    name: name.clone(),
                    source_frame: *source_frame,
                    quality: *quality,
                    registered: registered_names.contains(name.as_str()),
                    features: inputs.features.map(|f| f.keypoints.get(name).copied().unwrap_or(0)),
                    matches: inputs.features.map(|f| f.matches.get(name).copied().unwrap_or(0)),
                    points: inputs.model.map(|_| obs.map_or(0, |o| o.0)),
                    reprojection_px: obs.filter(|o| o.0 > 0).map(|o| o.1 / o.0 as f64),
                }
            })
            .collect();
        let mut r = CaptureReport {
            registered: images.iter().filter(|i| i.registered).count(),
            total: images.len(),
            mean_reprojection_px: inputs.model.and_then(mean_reprojection),
            points: inputs.model.map_or(0, |m| m.points.len()),
            coverage: inputs.model.and_then(coverage),
            groups: inputs.features.map(|f| groups(&images, f)).unwrap_or_default(),
            models: inputs.models,
            images,
            warnings: Vec::new(),
        };
        r.warnings = warnings(&r, inputs.model.is_some());
        r
    }

    /// Whether fewer than half of the photos registered (then `process` fails).
    pub fn too_few_registered(&self) -> bool {
        2 * self.registered < self.total
    }
}

/// Per image name: its observations and their summed point errors.
fn observations(m: &Model) -> HashMap<&str, (u32, f64)> {
    let names: HashMap<i32, &str> = m.images.iter().map(|i| (i.id, i.name.as_str())).collect();
    let mut out: HashMap<&str, (u32, f64)> = HashMap::new();
    for p in &m.points {
        for id in &p.image_ids {
            if let Some(n) = names.get(id) {
                let e = out.entry(n).or_default();
                e.0 += 1;
                e.1 += p.error;
            }
        }
    }
    out
}

fn mean_reprojection(m: &Model) -> Option<f64> {
    let n: usize = m.points.iter().map(|p| p.image_ids.len()).sum();
    (n > 0).then(|| m.points.iter().map(|p| p.error * p.image_ids.len() as f64).sum::<f64>() / n as f64)
}

/// Connected components of the photos under the verified pairs, largest
/// first (names in name order within each).
fn groups(images: &[ImageRow], f: &Features) -> Vec<Vec<String>> {
    let index: HashMap<&str, usize> = images.iter().enumerate().map(|(i, r)| (r.name.as_str(), i)).collect();
    let mut parent: Vec<usize> = (0..images.len()).collect();
    fn root(p: &mut [usize], mut i: usize) -> usize {
        while p[i] != i {
            p[i] = p[p[i]];
            i = p[i];
        }
        i
    }
    for (a, b) in &f.pairs {
        if let (Some(&a), Some(&b)) = (index.get(a.as_str()), index.get(b.as_str())) {
            let (ra, rb) = (root(&mut parent, a), root(&mut parent, b));
            parent[ra] = rb;
        }
    }
    let mut members: HashMap<usize, Vec<String>> = HashMap::new();
    for (i, row) in images.iter().enumerate() {
        members.entry(root(&mut parent, i)).or_default().push(row.name.clone());
    }
    let mut v: Vec<Vec<String>> = members.into_values().collect();
    v.sort_by(|a, b| b.len().cmp(&a.len()).then_with(|| a.cmp(b)));
    v
}

fn unit(v: [f64; 3]) -> Option<[f64; 3]> {
    let n = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
    (n > 1e-12).then(|| v.map(|x| x / n))
}

fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
}

fn coverage(m: &Model) -> Option<Coverage> {
    // Camera-to-world in OpenGL axes: the loader's focus rule applies as it is.
    let cams: Vec<(Mat3, [f64; 3])> =
        m.images.iter().filter_map(|i| Some(c2w_opengl(&quat_to_rotation(i.qvec).ok()?, i.tvec))).collect();
    if cams.len() < 2 {
        return None;
    }
    let focus = common_focus(&cams)?;
    let up = unit(cams.iter().fold([0.0; 3], |s, (r, _)| [s[0] + r[0][1], s[1] + r[1][1], s[2] + r[2][1]]))?;
    let dirs: Vec<[f64; 3]> =
        cams.iter().filter_map(|(_, c)| unit([c[0] - focus[0], c[1] - focus[1], c[2] - focus[2]])).collect();
    let mut max_angle: f64 = 0.0;
    for (i, a) in dirs.iter().enumerate() {
        for b in &dirs[i + 1..] {
            max_angle = max_angle.max(dot(*a, *b).clamp(-1.0, 1.0).acos().to_degrees());
        }
    }
    let e1 = unit(cross(up, if up[0].abs() < 0.9 { [1.0, 0.0, 0.0] } else { [0.0, 1.0, 0.0] }))?;
    let e2 = cross(up, e1);
    let mut az: Vec<f64> = dirs.iter().map(|d| dot(*d, e2).atan2(dot(*d, e1)).to_degrees()).collect();
    az.sort_by(f64::total_cmp);
    let gap = az.windows(2).map(|w| w[1] - w[0]).fold(360.0 - (az[az.len() - 1] - az[0]), f64::max);
    let el: Vec<f64> = dirs.iter().map(|d| dot(*d, up).clamp(-1.0, 1.0).asin().to_degrees()).collect();
    Some(Coverage {
        focus,
        max_angle_deg: max_angle,
        azimuth_deg: 360.0 - gap,
        elevation_deg: [
            el.iter().copied().fold(f64::INFINITY, f64::min),
            el.iter().copied().fold(f64::NEG_INFINITY, f64::max),
        ],
    })
}

/// `names` for a message: the first few and a count of the rest.
fn listed(names: &[String]) -> String {
    let head = names.iter().take(LISTED).cloned().collect::<Vec<_>>().join(", ");
    match names.len().saturating_sub(LISTED) {
        0 => head,
        n => format!("{head} and {n} more"),
    }
}

fn names_where(r: &CaptureReport, f: impl Fn(&ImageRow) -> bool) -> Vec<String> {
    r.images.iter().filter(|i| f(i)).map(|i| i.name.clone()).collect()
}

fn warnings(r: &CaptureReport, has_model: bool) -> Vec<Warning> {
    let mut w = Vec::new();
    let mut add = |kind, images: Vec<String>, message: String| w.push(Warning { kind, images, message });
    let mut scores: Vec<f32> = r.images.iter().map(|i| i.quality.blur_score).collect();
    scores.sort_by(f32::total_cmp);
    let median = scores.get(scores.len() / 2).copied().unwrap_or(0.0);
    let blurred = names_where(r, |i| i.quality.blur_score < BLURRED_FRACTION * median);
    if !blurred.is_empty() {
        let m = format!(
            "{} of {} photos are blurred (sharpness under {:.0}% of the capture's median): {}; re-shoot them or drop them",
            blurred.len(),
            r.total,
            100.0 * BLURRED_FRACTION,
            listed(&blurred)
        );
        add(WarningKind::Blurred, blurred, m);
    }
    let (lo, hi) = EXPOSURE_RANGE;
    let exposed = names_where(r, |i| !(lo..=hi).contains(&i.quality.brightness) || i.quality.clipped > MAX_CLIPPED);
    if !exposed.is_empty() {
        let m = format!(
            "{} photos are too dark, too bright or clipped: {}; lock the exposure and re-shoot them, or drop them",
            exposed.len(),
            listed(&exposed)
        );
        add(WarningKind::Exposure, exposed, m);
    }
    let flat = names_where(r, |i| i.features.is_some_and(|f| f < MIN_FEATURES));
    if !flat.is_empty() {
        let m = format!(
            "{} photos have under {MIN_FEATURES} features (little texture or out of focus): {}; include textured surroundings",
            flat.len(),
            listed(&flat)
        );
        add(WarningKind::LowTexture, flat, m);
    }
    if has_model {
        let lost = names_where(r, |i| !i.registered);
        if r.too_few_registered() {
            let m = format!(
                "COLMAP registered only {} of {} photos: the photos overlap too little (shoot with 60-80% overlap \
                 between neighbours, moving around the subject), are blurred, or see a subject without texture",
                r.registered, r.total
            );
            add(WarningKind::FewRegistered, lost.clone(), m);
        }
        if !lost.is_empty() {
            let m = format!(
                "COLMAP could not place {} of {} photos: {}; they share too few matches with the rest: add photos \
                 between them and their neighbours, or drop them",
                lost.len(),
                r.total,
                listed(&lost)
            );
            add(WarningKind::Unregistered, lost, m);
        }
    }
    if r.groups.len() > 1 {
        let sizes = r.groups.iter().map(|g| g.len().to_string()).collect::<Vec<_>>().join(", ");
        let apart: Vec<String> = r.groups[1..].iter().flatten().cloned().collect();
        let m = format!(
            "the photos fall into {} groups with too little overlap between them (sizes {sizes}); apart from the \
             largest: {}; take more photos bridging the groups, or drop the small ones",
            r.groups.len(),
            listed(&apart)
        );
        add(WarningKind::Disconnected, apart, m);
    }
    if let Some(e) = r.mean_reprojection_px.filter(|&e| e > MAX_REPROJECTION_PX) {
        let m = format!(
            "the mean reprojection error is {e:.2} px (over {MAX_REPROJECTION_PX} px): motion blur, rolling shutter \
             or a zoom that changed between photos; keep the zoom fixed and hold still"
        );
        add(WarningKind::Reprojection, Vec::new(), m);
    }
    if let Some(c) = r.coverage.as_ref().filter(|c| c.max_angle_deg < MIN_COVERAGE_DEG) {
        let m = format!(
            "the cameras see their focus from within {:.0} degrees: move around the subject (novel views far from \
             the photos will be poor)",
            c.max_angle_deg
        );
        add(WarningKind::NarrowCoverage, Vec::new(), m);
    }
    w
}

#[cfg(test)]
mod tests {
    use super::super::database::Features;
    use super::*;
    use ngp_core::nerf::colmap::{Image, Point};

    fn q(blur: f32, brightness: f32) -> Quality {
        Quality { blur_score: blur, brightness, clipped: 0.0 }
    }

    /// Cameras on a circle of radius 4 around the origin looking at it (OpenCV
    /// axes, y down = world -z), COLMAP world-to-camera poses.
    fn ring(n: usize, arc_deg: f64) -> Vec<Image> {
        (0..n)
            .map(|i| {
                let a = (i as f64 / (n - 1) as f64 * arc_deg).to_radians();
                let c = [4.0 * a.cos(), 4.0 * a.sin(), 0.0];
                let z = [-a.cos(), -a.sin(), 0.0];
                let y = [0.0, 0.0, -1.0];
                let x = cross(y, z);
                let r = [x, y, z]; // rows: world-to-camera
                let t = [0, 1, 2].map(|k| -dot(r[k], c));
                let qvec = ngp_core::nerf::colmap::model::rotation_to_quat(&r);
                Image { id: i as i32 + 1, qvec, tvec: t, camera_id: 1, name: format!("{i:02}.jpg") }
            })
            .collect()
    }

    #[test]
    fn the_report_finds_blur_unregistered_photos_groups_and_coverage() {
        let images = ring(6, 90.0);
        let points = vec![Point { id: 1, xyz: [0.0; 3], error: 0.5, image_ids: vec![1, 2, 3] }];
        let model = Model { cameras: Vec::new(), images: images[..5].to_vec(), points };
        let mut photos: Vec<_> = (0..8).map(|i| (format!("{i:02}.jpg"), q(100.0, 0.5), None)).collect();
        photos[2].1 = q(10.0, 0.5);
        photos[3].1 = q(100.0, 0.97);
        let mut f = Features::default();
        for p in &photos {
            f.keypoints.insert(p.0.clone(), 1000);
        }
        f.pairs = (0..5).map(|i| (format!("{i:02}.jpg"), format!("{:02}.jpg", i + 1))).collect();
        f.pairs.push(("06.jpg".into(), "07.jpg".into()));
        let r = CaptureReport::build(Inputs { photos, features: Some(&f), model: Some(&model), models: Some(1) });
        assert_eq!((r.registered, r.total, r.points), (5, 8, 1));
        assert_eq!(r.groups.iter().map(Vec::len).collect::<Vec<_>>(), vec![6, 2]);
        assert_eq!(r.warnings[3].images, vec!["06.jpg", "07.jpg"]);
        let kinds: Vec<WarningKind> = r.warnings.iter().map(|w| w.kind).collect();
        use WarningKind::*;
        assert_eq!(kinds, vec![Blurred, Exposure, Unregistered, Disconnected]);
        assert_eq!(r.warnings[0].images, vec!["02.jpg"]);
        assert_eq!(r.warnings[2].images, vec!["05.jpg", "06.jpg", "07.jpg"]);
        let c = r.coverage.as_ref().unwrap();
        assert!(c.focus.iter().all(|x| x.abs() < 1e-6), "{c:?}");
        // Five of six cameras on a 90-degree arc: 72 degrees apart at most.
        assert!((c.max_angle_deg - 72.0).abs() < 1e-6 && (c.azimuth_deg - 72.0).abs() < 1e-6, "{c:?}");
        assert!(c.elevation_deg.iter().all(|e| e.abs() < 1e-6), "{c:?}");
        assert_eq!(r.images[0].reprojection_px, Some(0.5));
        assert_eq!(r.images[4].points, Some(0));
        assert!(!r.too_few_registered());
    }

    #[test]
    fn few_registered_photos_and_a_narrow_capture_are_flagged() {
        let images = ring(3, 20.0);
        let model = Model { cameras: Vec::new(), images, points: Vec::new() };
        let photos: Vec<_> = (0..7).map(|i| (format!("{i:02}.jpg"), q(100.0, 0.5), None)).collect();
        let r = CaptureReport::build(Inputs { photos, features: None, model: Some(&model), models: None });
        assert!(r.too_few_registered());
        let kinds: Vec<WarningKind> = r.warnings.iter().map(|w| w.kind).collect();
        assert_eq!(kinds, vec![WarningKind::FewRegistered, WarningKind::Unregistered, WarningKind::NarrowCoverage]);
    }
}
