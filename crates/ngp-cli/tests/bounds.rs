//! Second tier: a real capture whose sparse points hug the object still
//! trains. fox as a COLMAP model whose points are shrunk to an eighth
//! around its focus (a cube of 1 holds them; before the camera bound that
//! was its cube, and it trained to 7.9 dB): the loader's cube holds the
//! cameras, and held-out photos reach a working PSNR; forced back into a
//! cube of 1, training warns that the image is unexplained. Skips when
//! ../shared/data is absent.

use std::path::Path;
use std::process::Command;

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// Runs ngp (training and evaluation on the CPU); its stdout and stderr together.
fn ngp(args: &[&str]) -> String {
    let device: &[&str] = if args[0] == "convert" { &[] } else { &["--device", "cpu"] };
    let o = Command::new(env!("CARGO_BIN_EXE_ngp")).args(args).args(device).output().unwrap();
    let out = format!("{}{}", String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr));
    assert!(o.status.success(), "{out}");
    out
}

#[test]
#[ignore = "slow (second tier): cargo test --release --workspace -- --ignored"]
fn a_capture_whose_points_hug_the_object_still_trains() {
    let fox = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data/nerf/fox");
    if !fox.join("transforms.json").exists() {
        eprintln!("skipped: {} is absent", fox.display());
        return;
    }
    let d = tempfile::tempdir().unwrap();
    let scene = d.path().join("fox");
    ngp(&["convert", s(&fox), "--to", "colmap", "--out", s(&scene), "--skip-missing-images", "--text"]);
    // The converter's lattice fills the scene's cube; an eighth of it hugs the fox.
    let pts = scene.join("sparse/0/points3D.txt");
    let text = std::fs::read_to_string(&pts).unwrap();
    let shrunk: Vec<String> = text
        .lines()
        .map(|l| {
            if l.starts_with('#') {
                return l.to_string();
            }
            let w: Vec<&str> = l.split_whitespace().collect();
            let xyz = w[1..4].iter().map(|x| (x.parse::<f64>().unwrap() / 8.0).to_string());
            std::iter::once(w[0].to_string())
                .chain(xyz)
                .chain(w[4..].iter().map(|x| x.to_string()))
                .collect::<Vec<_>>()
                .join(" ")
        })
        .collect();
    std::fs::write(&pts, shrunk.join("\n") + "\n").unwrap();
    let run = d.path().join("run");
    let out = ngp(&["train", s(&scene), "--seconds", "60", "--seed", "7", "--out", s(&run)]);
    assert!(out.contains("aabb_scale 4 to hold the cameras (95% of the sparse points fit in 1"), "{out}");
    assert!(!out.contains("most of each image is unexplained"), "{out}");
    let json = d.path().join("eval.json");
    ngp(&["eval", s(&run.join("snapshot.ngp")), s(&scene), "--split", "test", "--views", "3", "--json", s(&json)]);
    let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let psnr = v["mean_psnr"].as_f64().unwrap();
    eprintln!("held-out PSNR {psnr:.2} dB after 60 s");
    assert!(psnr > 18.0, "held-out PSNR {psnr:.2} dB after 60 s");
    // The old cube, asked for: training says the image is unexplained and what to do.
    let small = d.path().join("small");
    let args =
        ["train", s(&scene), "--aabb-scale", "1", "--steps", "410", "--seed", "7", "--quiet", "--out", s(&small)];
    let out = ngp(&args);
    assert!(out.contains("most of each image is unexplained") && out.contains("--aabb-scale 4"), "{out}");
}
