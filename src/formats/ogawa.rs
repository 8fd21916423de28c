//! Ogawa, the binary container under Alembic (`.abc`): a tree of groups and data blocks
//! addressed by absolute file offsets.
//!
//! Layout, all integers little-endian: a 16-byte header (`"Ogawa"`, a frozen flag `0xff` once
//! the writer closed the file cleanly, a big-endian `u16` version 1, the `u64` offset of the
//! root group), then anywhere after it:
//! - a **group** at offset `g`: `u64 n`, then `n` `u64` child offsets. A child offset with
//!   the top bit set is a data block (offset in the low 63 bits), otherwise a group; `0` is an
//!   empty group and `0x8000_0000_0000_0000` an empty data block.
//! - a **data block** at offset `d`: `u64 size`, then `size` bytes.
//!
//! The reader seeks and reads only what is asked for; every count and size is checked against
//! the file's length before anything is allocated from it.

use std::collections::HashMap;
use std::io::{Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};
use std::rc::Rc;

use super::{FormatError, Problem, Source, invalid, io_err};

const DATA_BIT: u64 = 0x8000_0000_0000_0000;
const HEADER: u64 = 16;

/// A child of a group: another group or a data block.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Node {
    /// A group at this offset (0: the empty group).
    Group(u64),
    /// A data block at this offset (0: the empty block).
    Data(u64),
}

/// An open Ogawa file.
pub(crate) struct Ogawa {
    path: PathBuf,
    /// Unbuffered: reads are positioned and mostly small, or whole samples.
    file: Source,
    len: u64,
    root: u64,
    /// Groups already read, by offset (a property's group is asked for at every sample).
    groups: HashMap<u64, Rc<[Node]>>,
    /// Children held in `groups`.
    cached: usize,
}

impl Ogawa {
    /// Reads `file` (named `path` in messages) and checks its header: signature, frozen flag,
    /// version, root offset.
    pub(crate) fn open(path: &Path, file: Source) -> Result<Ogawa, FormatError> {
        let len = file.len();
        let mut o = Ogawa {
            path: path.to_path_buf(),
            file,
            len,
            root: 0,
            groups: HashMap::new(),
            cached: 0,
        };
        if len < HEADER {
            return Err(invalid(
                path,
                Problem::Truncated {
                    what: "Ogawa header",
                    expected: HEADER,
                    actual: len,
                },
            ));
        }
        let mut header = [0u8; HEADER as usize];
        o.read_at(0, &mut header)?;
        if header.starts_with(&[0x89, b'H', b'D', b'F', b'\r', b'\n', 0x1a, b'\n']) {
            return Err(invalid(
                path,
                Problem::Unsupported {
                    format: "Alembic",
                    detail: "an HDF5 archive (Alembic's old back end); re-export it as Ogawa \
                             (the default of every current writer)"
                        .into(),
                },
            ));
        }
        if &header[..5] != b"Ogawa" {
            return Err(invalid(
                path,
                Problem::BadSignature {
                    format: "Alembic (Ogawa)",
                },
            ));
        }
        if header[5] != 0xff {
            return Err(o.malformed(
                "the writer did not close the file (Ogawa frozen flag not set): it is incomplete",
            ));
        }
        let version = u16::from_be_bytes([header[6], header[7]]);
        if version != 1 {
            return Err(invalid(
                path,
                Problem::UnsupportedVersion {
                    format: "Ogawa",
                    version: version as i64,
                },
            ));
        }
        o.root = u64::from_le_bytes(header[8..16].try_into().expect("8 bytes"));
        if o.root < HEADER || o.root >= len {
            return Err(o.malformed(format!("root group offset {} is outside the file", o.root)));
        }
        Ok(o)
    }

    /// The file's path (for messages).
    pub(crate) fn path(&self) -> &Path {
        &self.path
    }

    /// The file's length in bytes.
    pub(crate) fn len(&self) -> u64 {
        self.len
    }

    /// The root group's offset.
    pub(crate) fn root(&self) -> u64 {
        self.root
    }

    /// An error naming the file: the Ogawa/Alembic structure is broken.
    pub(crate) fn malformed(&self, detail: impl Into<String>) -> FormatError {
        invalid(
            &self.path,
            Problem::Malformed {
                format: "Alembic",
                detail: detail.into(),
            },
        )
    }

    fn read_at(&mut self, pos: u64, buf: &mut [u8]) -> Result<(), FormatError> {
        let end = pos.checked_add(buf.len() as u64);
        if end.is_none_or(|e| e > self.len) {
            return Err(self.malformed(format!(
                "a block at offset {pos} of {} bytes runs past the end of the file ({} bytes)",
                buf.len(),
                self.len
            )));
        }
        let path = self.path.clone();
        self.file
            .seek(SeekFrom::Start(pos))
            .map_err(|e| io_err(&path, e))?;
        self.file.read_exact(buf).map_err(|e| io_err(&path, e))
    }

    fn u64_at(&mut self, pos: u64) -> Result<u64, FormatError> {
        let mut b = [0u8; 8];
        self.read_at(pos, &mut b)?;
        Ok(u64::from_le_bytes(b))
    }

    /// The children of the group at `offset` (none for the empty group).
    pub(crate) fn group(&mut self, offset: u64) -> Result<Rc<[Node]>, FormatError> {
        if offset == 0 {
            return Ok(Rc::from([]));
        }
        if let Some(g) = self.groups.get(&offset) {
            return Ok(g.clone());
        }
        if offset < HEADER {
            return Err(self.malformed(format!("a group at offset {offset}, inside the header")));
        }
        let n = self.u64_at(offset)?;
        // Each child takes 8 bytes after the count: bound n by the bytes left.
        let room = (self.len - offset - 8) / 8;
        if n > room {
            return Err(self.malformed(format!(
                "the group at offset {offset} declares {n} children, more than the {room} the file has room for"
            )));
        }
        let mut raw = vec![0u8; 8 * n as usize];
        self.read_at(offset + 8, &mut raw)?;
        let nodes: Rc<[Node]> = raw
            .chunks_exact(8)
            .map(|c| {
                let v = u64::from_le_bytes(c.try_into().expect("8 bytes"));
                if v & DATA_BIT != 0 {
                    Node::Data(v & !DATA_BIT)
                } else {
                    Node::Group(v)
                }
            })
            .collect();
        // Bounded: a file that makes the reader visit more than this is read uncached.
        if self.cached + nodes.len() <= 1 << 22 {
            self.cached += nodes.len();
            self.groups.insert(offset, nodes.clone());
        }
        Ok(nodes)
    }

    /// The size of the data block at `offset` (0 for the empty block), checked to fit in the
    /// file.
    pub(crate) fn data_size(&mut self, offset: u64) -> Result<u64, FormatError> {
        if offset == 0 {
            return Ok(0);
        }
        if offset < HEADER {
            return Err(self.malformed(format!(
                "a data block at offset {offset}, inside the header"
            )));
        }
        let size = self.u64_at(offset)?;
        if size > self.len - offset - 8 {
            return Err(self.malformed(format!(
                "the data block at offset {offset} declares {size} bytes, past the end of the file"
            )));
        }
        Ok(size)
    }

    /// Reads `buf.len()` bytes of the data block at `offset`, from byte `skip` of its content.
    pub(crate) fn read_data(
        &mut self,
        offset: u64,
        skip: u64,
        buf: &mut [u8],
    ) -> Result<(), FormatError> {
        let size = self.data_size(offset)?;
        if skip.saturating_add(buf.len() as u64) > size {
            return Err(self.malformed(format!(
                "reading {} bytes at {skip} of the {size}-byte data block at offset {offset}",
                buf.len()
            )));
        }
        if buf.is_empty() {
            return Ok(());
        }
        self.read_at(offset + 8 + skip, buf)
    }

    /// The whole content of the data block at `offset`, refused above `limit` bytes (the
    /// caller's bound for what the block can sensibly hold).
    pub(crate) fn data(&mut self, offset: u64, limit: u64) -> Result<Vec<u8>, FormatError> {
        let size = self.data_size(offset)?;
        if size > limit {
            return Err(self.malformed(format!(
                "the data block at offset {offset} holds {size} bytes, more than the {limit} expected there"
            )));
        }
        let mut buf = vec![0u8; size as usize];
        self.read_data(offset, 0, &mut buf)?;
        Ok(buf)
    }
}

/// Writes an Ogawa file: data blocks as they come, each group once its children are written
/// (so a writer streams samples and writes the tree that points at them last), the root's
/// offset and the frozen flag at the end. The file appears under its name only when
/// [`OgawaWriter::finish`] succeeds.
pub(crate) struct OgawaWriter {
    partial: super::writer::Partial,
    path: PathBuf,
    /// Bytes written so far: the next block's offset.
    at: u64,
}

impl OgawaWriter {
    /// Starts `path` with an unfrozen header (no root yet).
    pub(crate) fn create(path: &Path) -> Result<OgawaWriter, FormatError> {
        let mut w = OgawaWriter {
            partial: super::writer::Partial::create(path)?,
            path: path.to_path_buf(),
            at: 0,
        };
        let mut header = [0u8; HEADER as usize];
        header[..5].copy_from_slice(b"Ogawa");
        header[6..8].copy_from_slice(&1u16.to_be_bytes());
        w.put(&header)?;
        Ok(w)
    }

    fn put(&mut self, bytes: &[u8]) -> Result<(), FormatError> {
        use std::io::Write;
        self.partial
            .file()
            .write_all(bytes)
            .map_err(|e| io_err(&self.path, e))?;
        self.at += bytes.len() as u64;
        Ok(())
    }

    /// Writes a data block of `parts` one after the other (the empty block when they hold
    /// no bytes).
    pub(crate) fn data(&mut self, parts: &[&[u8]]) -> Result<Node, FormatError> {
        let size: usize = parts.iter().map(|p| p.len()).sum();
        if size == 0 {
            return Ok(Node::Data(0));
        }
        let offset = self.at;
        self.put(&(size as u64).to_le_bytes())?;
        for p in parts {
            self.put(p)?;
        }
        Ok(Node::Data(offset))
    }

    /// Writes a group of `children` (the empty group when there are none).
    pub(crate) fn group(&mut self, children: &[Node]) -> Result<Node, FormatError> {
        if children.is_empty() {
            return Ok(Node::Group(0));
        }
        let offset = self.at;
        let mut bytes = Vec::with_capacity(8 + 8 * children.len());
        bytes.extend_from_slice(&(children.len() as u64).to_le_bytes());
        for c in children {
            let v = match *c {
                Node::Group(g) => g,
                Node::Data(d) => d | DATA_BIT,
            };
            bytes.extend_from_slice(&v.to_le_bytes());
        }
        self.put(&bytes)?;
        Ok(Node::Group(offset))
    }

    /// Writes the root group of `children` (not empty), points the header at it, sets the
    /// frozen flag and moves the file into place.
    pub(crate) fn finish(mut self, children: &[Node]) -> Result<(), FormatError> {
        debug_assert!(!children.is_empty(), "the root group has children");
        let root = self.at;
        self.group(children)?;
        let path = self.path.clone();
        let err = |e| io_err(&path, e);
        self.partial.patch(5, &[0xff]).map_err(err)?;
        self.partial.patch(8, &root.to_le_bytes()).map_err(err)?;
        self.partial.commit().map_err(err)
    }
}
