//! What COLMAP's database (`database.db`, SQLite) says per image: its
//! features (keypoints) and its geometrically verified matches.

use std::collections::HashMap;
use std::path::Path;

/// COLMAP's pair id base: `pair_id = id1 * PAIR_BASE + id2` with `id1 < id2`.
const PAIR_BASE: i64 = 2_147_483_647;
/// Inlier matches for two images to count as overlapping (COLMAP's
/// `Mapper.min_num_matches` default).
pub const MIN_PAIR_MATCHES: u32 = 15;

/// Per image, by file name.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Features {
    /// Each image's keypoint count.
    pub keypoints: HashMap<String, u32>,
    /// Each image's verified inlier matches, summed over its pairs.
    pub matches: HashMap<String, u32>,
    /// The image pairs with at least [`MIN_PAIR_MATCHES`] inliers.
    pub pairs: Vec<(String, String)>,
}

/// Reads `db`; an error names the file and what was wrong.
pub fn read(db: &Path) -> Result<Features, String> {
    let fail = |e: rusqlite::Error| format!("{}: {e}", db.display());
    if !db.is_file() {
        return Err(format!("{}: no such file", db.display()));
    }
    // Immutable: a reader leaves no -wal / -shm files beside the database.
    let flags = rusqlite::OpenFlags::SQLITE_OPEN_READ_ONLY
        | rusqlite::OpenFlags::SQLITE_OPEN_NO_MUTEX
        | rusqlite::OpenFlags::SQLITE_OPEN_URI;
    let uri = format!("file:{}?immutable=1", db.display().to_string().replace('?', "%3f").replace('#', "%23"));
    let c = rusqlite::Connection::open_with_flags(uri, flags).map_err(fail)?;
    let mut names = HashMap::new();
    let mut q = c.prepare("SELECT image_id, name FROM images").map_err(fail)?;
    for row in q.query_map([], |r| Ok((r.get::<_, i64>(0)?, r.get::<_, String>(1)?))).map_err(fail)? {
        let (id, name) = row.map_err(fail)?;
        names.insert(id, name);
    }
    let mut out = Features::default();
    let mut q = c.prepare("SELECT image_id, rows FROM keypoints").map_err(fail)?;
    for row in q.query_map([], |r| Ok((r.get::<_, i64>(0)?, r.get::<_, i64>(1)?))).map_err(fail)? {
        let (id, n) = row.map_err(fail)?;
        if let Some(name) = names.get(&id) {
            out.keypoints.insert(name.clone(), n.max(0) as u32);
        }
    }
    let mut q = c.prepare("SELECT pair_id, rows FROM two_view_geometries WHERE rows > 0").map_err(fail)?;
    for row in q.query_map([], |r| Ok((r.get::<_, i64>(0)?, r.get::<_, i64>(1)?))).map_err(fail)? {
        let (pair, n) = row.map_err(fail)?;
        let (a, b) = (pair / PAIR_BASE, pair % PAIR_BASE);
        let (Some(a), Some(b)) = (names.get(&a), names.get(&b)) else { continue };
        let n = n.max(0) as u32;
        *out.matches.entry(a.clone()).or_default() += n;
        *out.matches.entry(b.clone()).or_default() += n;
        if n >= MIN_PAIR_MATCHES {
            out.pairs.push((a.clone(), b.clone()));
        }
    }
    Ok(out)
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// A database with COLMAP's three tables ngp reads, its images, keypoint
    /// counts and verified pairs (by index into `images`, with inliers).
    pub fn write_db(path: &Path, images: &[&str], keypoints: &[i64], pairs: &[(usize, usize, i64)]) {
        let c = rusqlite::Connection::open(path).unwrap();
        c.execute_batch(
            "CREATE TABLE images (image_id INTEGER PRIMARY KEY, name TEXT NOT NULL UNIQUE, camera_id INTEGER NOT NULL);
             CREATE TABLE keypoints (image_id INTEGER PRIMARY KEY, rows INTEGER NOT NULL, cols INTEGER NOT NULL, data BLOB);
             CREATE TABLE two_view_geometries (pair_id INTEGER PRIMARY KEY, rows INTEGER NOT NULL, cols INTEGER NOT NULL,
                 data BLOB, config INTEGER NOT NULL);",
        )
        .unwrap();
        for (i, (name, k)) in images.iter().zip(keypoints).enumerate() {
            c.execute("INSERT INTO images VALUES (?1, ?2, 1)", rusqlite::params![i as i64 + 1, name]).unwrap();
            c.execute("INSERT INTO keypoints VALUES (?1, ?2, 6, NULL)", rusqlite::params![i as i64 + 1, k]).unwrap();
        }
        for &(a, b, n) in pairs {
            let id = (a as i64 + 1) * PAIR_BASE + b as i64 + 1;
            c.execute("INSERT INTO two_view_geometries VALUES (?1, ?2, 2, NULL, 2)", rusqlite::params![id, n]).unwrap();
        }
    }

    #[test]
    fn keypoints_and_verified_matches_by_name() {
        let dir = tempfile::tempdir().unwrap();
        let db = dir.path().join("database.db");
        write_db(&db, &["a.jpg", "b.jpg", "c.jpg"], &[100, 200, 300], &[(0, 1, 40), (1, 2, 5)]);
        let f = read(&db).unwrap();
        assert_eq!(f.keypoints["c.jpg"], 300);
        assert_eq!((f.matches["a.jpg"], f.matches["b.jpg"], f.matches["c.jpg"]), (40, 45, 5));
        assert_eq!(f.pairs, vec![("a.jpg".to_string(), "b.jpg".to_string())]);
        let e = read(&dir.path().join("none.db")).unwrap_err();
        assert!(e.contains("none.db"), "{e}");
    }
}
