//! Second tier: a point cloud of lego after 2 minutes of training lies on
//! the object: at least 95% of its (point, training view) projections land
//! on the view's silhouette (alpha). Skips when ../shared/data is absent.

use std::path::Path;
use std::process::Command;

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

#[test]
#[ignore = "slow (second tier): cargo test --release --workspace -- --ignored"]
fn lego_points_lie_on_its_silhouettes_after_two_minutes() {
    let lego = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data/nerf/lego");
    if !lego.join("transforms_train.json").exists() {
        eprintln!("skipped: {} is absent", lego.display());
        return;
    }
    let d = tempfile::tempdir().unwrap();
    let run = d.path().join("run");
    let ngp = |args: &[&str]| {
        let o = Command::new(env!("CARGO_BIN_EXE_ngp")).args(args).output().unwrap();
        assert!(o.status.success(), "{}\n{}", String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr));
        String::from_utf8_lossy(&o.stdout).to_string()
    };
    ngp(&["train", s(&lego), "--seconds", "120", "--out", s(&run), "--quiet", "--device", "cpu"]);
    let json = d.path().join("points.json");
    let ply = d.path().join("lego.ply");
    let out =
        ngp(&["export", s(&run.join("snapshot.ngp")), "--points", s(&ply), "--json", s(&json), "--device", "cpu"]);
    let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let f = v["silhouette_fraction"].as_f64().unwrap();
    assert!(f >= 0.95, "{:.2}% on the silhouettes: {out}", 100.0 * f);
    assert!(v["points"].as_u64().unwrap() > 100_000, "{v}");
}
