//! `ngp check SCENE|INPUT`: the capture check as a table (per image its
//! sharpness, exposure, registration, features, matches and reprojection
//! error), the capture's summary and warnings; `--against` aligns the
//! scene's cameras to known ones; `--json` writes it all.

use std::path::PathBuf;

use anyhow::Result;
use ngp::capture::{self, CaptureReport, PoseComparison};

#[derive(clap::Args)]
pub struct CheckArgs {
    /// A scene folder made by `ngp process` (or any COLMAP scene folder), a
    /// folder of photos, or a video.
    pub input: PathBuf,
    /// Known cameras to compare the scene's with (a transforms file or a
    /// scene folder): each camera's rotation and centre error after a
    /// similarity alignment.
    #[arg(long)]
    pub against: Option<PathBuf>,
    /// A video: frames picked, as `ngp process` would.
    #[arg(long, default_value_t = capture::DEFAULT_FRAMES)]
    pub frames: usize,
    /// Write the report (and the comparison) as JSON.
    #[arg(long)]
    pub json: Option<PathBuf>,
}

pub fn run(a: CheckArgs) -> Result<()> {
    let report = capture::check(&a.input, a.frames)?;
    print_report(&report);
    let comparison = a.against.as_ref().map(|r| capture::compare_poses(&a.input, r)).transpose()?;
    if let Some(c) = &comparison {
        print_comparison(c, a.against.as_deref().unwrap_or(std::path::Path::new("")));
    }
    let json = serde_json::json!({ "report": report, "against": comparison });
    crate::output::write_json(a.json, &json)
}

fn opt<T: std::fmt::Display>(v: Option<T>) -> String {
    v.map_or_else(|| "-".into(), |x| x.to_string())
}

/// Prints the per-image table, the summary and the warnings.
pub fn print_report(r: &CaptureReport) {
    let has_model = r.images.iter().any(|i| i.points.is_some());
    println!(
        "{:<24} {:>9} {:>6} {:>6} {:>4} {:>8} {:>8} {:>7} {:>8}",
        "image", "sharpness", "bright", "clip%", "reg", "features", "matches", "points", "reproj"
    );
    for i in &r.images {
        let reg = if !has_model {
            "-"
        } else if i.registered {
            "yes"
        } else {
            "NO"
        };
        println!(
            "{:<24} {:>9.1} {:>6.2} {:>6.1} {:>4} {:>8} {:>8} {:>7} {:>8}",
            i.name,
            i.quality.blur_score,
            i.quality.brightness,
            100.0 * i.quality.clipped,
            reg,
            opt(i.features),
            opt(i.matches),
            opt(i.points),
            i.reprojection_px.map_or_else(|| "-".into(), |e| format!("{e:.2} px")),
        );
    }
    if has_model {
        println!(
            "registered {} of {} images; {} sparse points; mean reprojection error {}",
            r.registered,
            r.total,
            r.points,
            r.mean_reprojection_px.map_or_else(|| "-".into(), |e| format!("{e:.3} px"))
        );
    } else {
        println!("{} images (no COLMAP model yet: `ngp process` makes one)", r.total);
    }
    if let Some(c) = &r.coverage {
        println!(
            "coverage around the cameras' focus: {:.0} degrees between the farthest cameras, {:.0} degrees of azimuth, \
             elevation {:.0} to {:.0} degrees",
            c.max_angle_deg, c.azimuth_deg, c.elevation_deg[0], c.elevation_deg[1]
        );
    }
    if r.groups.len() > 1 {
        let sizes: Vec<usize> = r.groups.iter().map(Vec::len).collect();
        println!("groups of photos connected by matches: sizes {sizes:?}");
    }
    if r.warnings.is_empty() {
        println!("no warnings");
    }
    for w in &r.warnings {
        println!("warning: {}", w.message);
    }
}

fn print_comparison(c: &PoseComparison, reference: &std::path::Path) {
    let e = &c.errors;
    println!(
        "against {}: {} cameras matched; after a similarity alignment, rotation error median {:.3} / max {:.3} degrees, \
         centre error median {:.3}% / max {:.3}% of the cameras' spread",
        reference.display(),
        c.matched,
        e.median_rotation_deg,
        e.max_rotation_deg,
        e.median_centre_pct,
        e.max_centre_pct
    );
    if !c.unmatched.is_empty() {
        println!("{} images have no reference camera: {}", c.unmatched.len(), c.unmatched.join(", "));
    }
}
