//! Writers of other formats from a `.fsk` file: [`gltf`], a skinned glTF 2.0 asset for
//! engines. They share the glTF byte-level pieces (base64, GLB framing, component types) with
//! the reader, [`crate::formats::gltf`], through `formats::gltf_bytes`.

pub mod gltf;
