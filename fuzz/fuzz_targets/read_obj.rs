//! Fuzz the OBJ parser (positions, faces, `vt`, `vn`, `usemtl`, `mtllib`): any bytes must
//! give a mesh or an error, never a panic.
//! Run: `RUSTC_BOOTSTRAP=1 cargo fuzz run read_obj fuzz/corpus/read_obj` (see fuzz/README.md).
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let text = String::from_utf8_lossy(data);
    if let Ok((mesh, extras)) = flatskin::formats::obj::parse_obj_with_extras(&text) {
        let corners = 3 * mesh.triangles.len();
        for (_, index) in extras.uv.iter() {
            assert_eq!(index.len(), corners);
        }
        for (_, index) in extras.normals.iter() {
            assert_eq!(index.len(), corners);
        }
    }
});
