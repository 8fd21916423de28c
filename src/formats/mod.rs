//! Input and output formats: OBJ meshes, OBJ sequences, Point Cache 2 and MDD; Alembic and
//! USD in and out; glTF 2.0 in.
//!
//! Readers know no solver: they turn files into a [`Mesh`](crate::Mesh), a [`Cache`](crate::Cache) or a whole
//! [`Animation`](crate::Animation), checking sizes against headers before allocating, and every error names the
//! file and the problem.

pub mod alembic;
mod alembic_out;
pub mod gltf;
pub(crate) mod gltf_bytes;
pub mod mdd;
pub mod obj;
mod ogawa;
pub mod pc2;
pub mod sequence;
pub mod usd;
mod usd_out;
mod writer;

mod bytes;
mod detection;
mod error;
mod loading;
mod options;
mod scene;
mod split;

pub use alembic::read_alembic;
pub use bytes::*;
pub use detection::*;
pub use error::*;
pub use gltf::read_gltf;
pub use loading::*;
pub use mdd::{read_mdd, write_mdd};
pub use obj::{read_obj, write_obj};
pub use options::*;
pub use pc2::{read_pc2, write_pc2};
pub use scene::*;
pub use sequence::{read_sequence, write_sequence};
pub use usd::read_usd;
pub use writer::CacheWriter;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_failed_write_leaves_the_old_file_and_no_temporary() {
        let dir = std::env::temp_dir().join(format!("flatskin-write-file-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("out.pc2");
        std::fs::write(&path, b"old").unwrap();
        let e = write_file(&path, |w| {
            std::io::Write::write_all(w, b"half of the new")?;
            Err::<(), _>(std::io::Error::other("disk full"))
        })
        .unwrap_err();
        assert!(e.to_string().contains("out.pc2") && e.to_string().contains("disk full"));
        assert_eq!(std::fs::read(&path).unwrap(), b"old");
        write_file(&path, |w| std::io::Write::write_all(w, b"new")).unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), b"new");
        let left: Vec<_> = std::fs::read_dir(&dir).unwrap().collect();
        assert_eq!(left.len(), 1, "a temporary file was left behind");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
