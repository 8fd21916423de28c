//! What the fuzz targets share: reading bytes as a named input, and checking what a reader
//! returns against the invariants every caller relies on.

use std::path::Path;

use flatskin::formats::{ReadOptions, read_cache_bytes};

/// Reads `data` as a file called `name` (its extension picks the reader). An error is fine;
/// a result must be self-consistent: N vertices, P >= 1 whole frames, finite positions, every
/// first-mesh triangle inside N.
pub fn read(data: &[u8], name: &str) {
    let Ok(loaded) = read_cache_bytes(Path::new(name), data.to_vec(), &ReadOptions::default())
    else {
        return;
    };
    let cache = &loaded.cache;
    assert!(cache.vertices > 0, "{name}: a cache of no vertices");
    assert_eq!(
        cache.positions.len() % cache.vertices,
        0,
        "{name}: a partial frame"
    );
    assert!(!cache.positions.is_empty(), "{name}: no frame");
    assert!(
        cache.positions.iter().flatten().all(|x| x.is_finite()),
        "{name}: a non-finite position"
    );
    if let Some(mesh) = &loaded.first_mesh {
        assert_eq!(
            mesh.positions.len(),
            cache.vertices,
            "{name}: rest and frames differ"
        );
        let n = mesh.positions.len() as u32;
        assert!(
            mesh.triangles.iter().flatten().all(|&i| i < n),
            "{name}: a triangle outside the mesh"
        );
    }
}
