//! Frames kept in a file and read through a memory map: the path for clips larger than memory.
//!
//! An encode reads every frame several times (the fit's passes over the data, the quantiser's
//! refinement, the rate control's measurements). With the frames mapped, the kernel reads them
//! from the file on each pass and may drop them again under memory pressure, instead of the
//! process holding all of them. The map is one of two files:
//!
//! - the input itself, when its bytes are already the positions the codec uses (PC2's
//!   little-endian xyz f32 triples, on a little-endian machine), mapped read-only;
//! - a *spool*: a temporary file the reader writes converted positions into (MDD's big-endian
//!   floats, axes turned by `ReadOptions::up`), mapped read-write so that the kernel writes its pages
//!   back to the file, not to memory. It is deleted at once (Unix: the map keeps its pages) or
//!   when the frames are dropped.

use std::fs::{File, OpenOptions};
use std::io;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};

use memmap2::{Mmap, MmapMut, MmapOptions};

/// Bytes of one position (xyz f32).
const POSITION_BYTES: usize = 12;

/// Positions (xyz f32, frame-major) read through a memory map of a file.
pub struct MappedFrames {
    map: Map,
    /// Byte offset of the first position in the map (a multiple of 4).
    offset: usize,
    /// Positions from `offset`.
    len: usize,
    /// A spool the system could not delete while mapped (not Unix): deleted on drop, after
    /// the map (fields drop in order).
    _spool: Option<SpoolFile>,
}

/// A spool's path, deleted when dropped.
struct SpoolFile(PathBuf);

impl Drop for SpoolFile {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.0);
    }
}

enum Map {
    Input(Mmap),
    Spool(MmapMut),
}

impl MappedFrames {
    /// Maps `count` positions stored from byte `offset` of `file` as little-endian xyz f32.
    ///
    /// The file must not change while it is mapped (a writer truncating it would make reads
    /// fail); the CLI refuses to write over its own input for the same reason.
    ///
    /// # Errors
    /// When the file is shorter than `offset + 12 count`, the offset is not a multiple of 4,
    /// the machine is big-endian (the bytes are not its floats: spool instead), or the
    /// system refuses the map.
    pub fn map_input(file: &File, offset: u64, count: usize) -> io::Result<MappedFrames> {
        if !cfg!(target_endian = "little") {
            return Err(io::Error::new(
                io::ErrorKind::Unsupported,
                "little-endian floats cannot be mapped on a big-endian machine",
            ));
        }
        let bytes = count
            .checked_mul(POSITION_BYTES)
            .and_then(|b| usize::try_from(offset).ok()?.checked_add(b))
            .ok_or_else(|| io::Error::new(io::ErrorKind::InvalidInput, "too large to map"))?;
        if !offset.is_multiple_of(4) {
            return Err(io::Error::new(
                io::ErrorKind::InvalidInput,
                "positions do not start on a 4-byte boundary",
            ));
        }
        if file.metadata()?.len() < bytes as u64 {
            return Err(io::Error::new(
                io::ErrorKind::UnexpectedEof,
                "the file is shorter than its positions",
            ));
        }
        // SAFETY: the map is read-only and private to this process; its contents change only
        // if another process writes the file meanwhile, which the documentation rules out.
        let map = unsafe { MmapOptions::new().len(bytes.max(1)).map(file)? };
        MappedFrames::checked(Map::Input(map), offset as usize, count, None)
    }

    /// A spool of `count` positions (all zero) in a new temporary file in `dir`, to fill
    /// through [`MappedFrames::positions_mut`].
    ///
    /// # Errors
    /// When the file cannot be made, sized (a full disk) or mapped.
    pub fn spool(count: usize, dir: &Path) -> io::Result<MappedFrames> {
        static SPOOLS: AtomicUsize = AtomicUsize::new(0);
        let bytes = count
            .checked_mul(POSITION_BYTES)
            .ok_or_else(|| io::Error::new(io::ErrorKind::InvalidInput, "too large to map"))?;
        let path = dir.join(format!(
            "flatskin-spool-{}-{}.f32",
            std::process::id(),
            SPOOLS.fetch_add(1, Ordering::Relaxed)
        ));
        let file = OpenOptions::new()
            .read(true)
            .write(true)
            .create_new(true)
            .open(&path)?;
        let made = (|| {
            file.set_len(bytes.max(1) as u64)?;
            // SAFETY: the file was made here under a fresh name and is deleted below (or on
            // drop); nothing else writes it.
            unsafe { MmapOptions::new().len(bytes.max(1)).map_mut(&file) }
        })();
        let map = match made {
            Ok(map) => map,
            Err(e) => {
                let _ = std::fs::remove_file(&path);
                return Err(e);
            }
        };
        // Unix keeps a deleted file's pages for as long as they are mapped.
        let spool = if cfg!(unix) && std::fs::remove_file(&path).is_ok() {
            None
        } else {
            Some(SpoolFile(path))
        };
        MappedFrames::checked(Map::Spool(map), 0, count, spool)
    }

    fn checked(
        map: Map,
        offset: usize,
        len: usize,
        spool: Option<SpoolFile>,
    ) -> io::Result<MappedFrames> {
        let frames = MappedFrames {
            map,
            offset,
            len,
            _spool: spool,
        };
        // The fit reads vertex by vertex across all frames, a page of each frame at a time:
        // the kernel's read-ahead would fetch many pages per touch and evict the ones in
        // use (measured: samba x32 mapped in a 600 MiB group read 1 GB/s and stalled).
        #[cfg(unix)]
        {
            let _ = match &frames.map {
                Map::Input(m) => m.advise(memmap2::Advice::Random),
                Map::Spool(m) => m.advise(memmap2::Advice::Random),
            };
        }
        // A map starts on a page boundary, so a 4-byte multiple offset aligns the floats.
        if !frames.bytes().as_ptr().cast::<[f32; 3]>().is_aligned() {
            return Err(io::Error::other("the map is not aligned for f32"));
        }
        Ok(frames)
    }

    fn bytes(&self) -> &[u8] {
        let map: &[u8] = match &self.map {
            Map::Input(m) => m,
            Map::Spool(m) => m,
        };
        &map[self.offset..self.offset + POSITION_BYTES * self.len]
    }

    /// The positions.
    pub fn positions(&self) -> &[[f32; 3]] {
        let bytes = self.bytes();
        // SAFETY: `[f32; 3]` is 12 bytes with alignment 4 and every bit pattern is a valid
        // value; `checked` made sure the start is aligned, and `bytes` holds exactly `len`
        // positions.
        unsafe { std::slice::from_raw_parts(bytes.as_ptr().cast::<[f32; 3]>(), self.len) }
    }

    /// The positions to write, for a spool; `None` for a mapped input (read-only).
    pub fn positions_mut(&mut self) -> Option<&mut [[f32; 3]]> {
        let Map::Spool(map) = &mut self.map else {
            return None;
        };
        let bytes = &mut map[self.offset..self.offset + POSITION_BYTES * self.len];
        // SAFETY: as in `positions`, and the borrow of `self` is exclusive.
        Some(unsafe {
            std::slice::from_raw_parts_mut(bytes.as_mut_ptr().cast::<[f32; 3]>(), self.len)
        })
    }

    /// Leaves out the first `count` positions (a rest block the reader skips).
    pub fn skip_front(&mut self, count: usize) {
        let count = count.min(self.len);
        self.offset += POSITION_BYTES * count;
        self.len -= count;
    }

    /// True when the positions live in a spool (a converted copy), false when they are the
    /// input file's own bytes.
    pub fn is_spool(&self) -> bool {
        matches!(self.map, Map::Spool(_))
    }
}

impl std::fmt::Debug for MappedFrames {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("MappedFrames")
            .field("positions", &self.len)
            .field("spool", &self.is_spool())
            .finish()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_mapped_input_reads_the_files_floats_after_the_offset() {
        let dir = std::env::temp_dir().join(format!("flatskin-mapped-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("floats.bin");
        let mut bytes = vec![0xAAu8; 8];
        for x in [1.0f32, -2.5, 3.25, 4.0, 5.5, -6.0] {
            bytes.extend_from_slice(&x.to_le_bytes());
        }
        std::fs::write(&path, &bytes).unwrap();
        let file = File::open(&path).unwrap();
        let mut frames = MappedFrames::map_input(&file, 8, 2).unwrap();
        assert_eq!(frames.positions(), &[[1.0, -2.5, 3.25], [4.0, 5.5, -6.0]]);
        assert!(frames.positions_mut().is_none());
        frames.skip_front(1);
        assert_eq!(frames.positions(), &[[4.0, 5.5, -6.0]]);
        assert!(
            MappedFrames::map_input(&file, 8, 3).is_err(),
            "past the end"
        );
        assert!(MappedFrames::map_input(&file, 6, 2).is_err(), "misaligned");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_spool_is_writable_and_leaves_no_file() {
        let dir = std::env::temp_dir().join(format!("flatskin-spool-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let mut frames = MappedFrames::spool(3, &dir).unwrap();
        assert_eq!(frames.positions(), &[[0.0; 3]; 3]);
        frames.positions_mut().unwrap()[1] = [7.0, 8.0, 9.0];
        assert_eq!(frames.positions()[1], [7.0, 8.0, 9.0]);
        drop(frames);
        assert_eq!(std::fs::read_dir(&dir).unwrap().count(), 0);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
