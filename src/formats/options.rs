//! What a caller asks of the readers: [`ReadOptions`] and its parts.

use std::path::PathBuf;

/// What to do with the extra rest block some MDD files carry.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum MddRestFrame {
    /// Keep it as frame 0 (nothing is lost; the default).
    #[default]
    Keep,
    /// Drop it.
    Skip,
}

pub use crate::animation::UpAxis;

/// Options for reading inputs.
#[derive(Clone, Debug, Default)]
pub struct ReadOptions {
    /// MDD extra rest block handling.
    pub mdd_rest_frame: MddRestFrame,
    /// Swap Y and Z of every frame position (a mirror: for files an old exporter wrote with
    /// the two swapped; to change the up axis use [`ReadOptions::up`]).
    pub swap_yz: bool,
    /// The up axis wanted: positions are rotated into it from the axis the file declares
    /// (Alembic and glTF: Y; USD: its stage's `upAxis`), or, for formats that declare none
    /// (PC2, MDD, OBJ), from the other axis. `None` keeps the coordinates as stored.
    pub up: Option<UpAxis>,
    /// The object to read from a file holding several meshes (Alembic, USD, glTF): its name
    /// or its path; `None` reads the one with the most vertices.
    pub object: Option<String>,
    /// The glTF animation to play: its name or index, or `all` for every one at once;
    /// `None` plays the first.
    pub animation: Option<String>,
    /// Where [`load_animation`](super::load_animation) keeps the frames.
    pub frames: FrameStorage,
}

/// Where [`load_animation`](super::load_animation) keeps an animation's frames.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub enum FrameStorage {
    /// Read into memory (the default).
    #[default]
    Memory,
    /// Read through a memory map ([`crate::mapped`]), for clips larger than memory: a PC2
    /// file's own bytes, or (MDD, or axes turned by [`ReadOptions::up`] or
    /// [`ReadOptions::swap_yz`]) a converted copy in a temporary file in `spool_dir`. The
    /// other formats are read into memory, with a note saying so.
    Mapped {
        /// The folder for temporary copies (the frames' size in bytes may be needed there).
        spool_dir: PathBuf,
    },
}
