//! The streaming decoder: frames out of a `.fsk` stream while its bytes still arrive.
//!
//! [`Decoder::new`] reads the header and the static chunks (rest pose, weights, topology),
//! which a GPU skinning path can take as they are; then [`Decoder::next_handles`] hands out
//! each frame's h matrices and [`Decoder::next_frame`] skins them into a caller-owned buffer
//! with the one skinning routine, [`crate::skinning::skin`]. A group's chunk is read only when
//! its first frame is asked for, so frame k comes out as soon as its group has arrived.
//! With a seekable reader, [`Decoder::seek`] jumps to any frame through the trailing index.

use std::io::{Read, Seek};

use crate::container::{
    self, CODING_QUANTISED, Chunk, ChunkReader, ContainerError, FEND, GRUP, Header, INDX, REST,
    TOPO, TRIC, WGHT,
};
use crate::skinning::{Affine, Weights, skin};

/// The weights as decoded: dense, or K influences per vertex.
enum WeightStore {
    Dense(Vec<f32>),
    Sparse {
        influences: usize,
        handles: Vec<u32>,
        values: Vec<f32>,
    },
}

impl WeightStore {
    fn view(&self) -> Weights<'_> {
        match self {
            WeightStore::Dense(w) => Weights::Dense(w),
            WeightStore::Sparse {
                influences,
                handles,
                values,
            } => Weights::Sparse {
                influences: *influences,
                handles,
                values,
            },
        }
    }
}

/// Decodes a `.fsk` stream (see the module documentation).
pub struct Decoder<R> {
    chunks: ChunkReader<R>,
    header: Header,
    rest: Vec<[f32; 3]>,
    weights: WeightStore,
    triangles: Option<Vec<[u32; 3]>>,
    /// Matrices of the group in hand, frame-major.
    group: Vec<Affine>,
    group_first: usize,
    /// Next frame to hand out.
    next: usize,
    finished: bool,
    /// Scratch for one frame's matrices in `next_frame`, allocated once.
    scratch: Vec<Affine>,
}

impl<R: Read> Decoder<R> {
    /// Reads the signature, version, header and static chunks.
    pub fn new(reader: R) -> Result<Decoder<R>, ContainerError> {
        let mut chunks = ChunkReader::new(reader)?;
        let header = chunks.header()?;
        let (n, h) = (header.vertices, header.handles);
        let mut rest = None;
        let mut weights = None;
        let mut triangles = None;
        while rest.is_none() || weights.is_none() {
            let c = chunks.next_chunk()?;
            match c.kind {
                REST if rest.is_none() => {
                    rest = Some(if header.codings.rest == CODING_QUANTISED {
                        container::read_quantised_rest(&c, n)?.dequantise()
                    } else {
                        let v = container::f32_values(&c, &c.decompress(0, 12 * n)?)?;
                        v.chunks_exact(3).map(|p| [p[0], p[1], p[2]]).collect()
                    });
                }
                WGHT if weights.is_none() => {
                    weights = Some(if header.codings.weights == CODING_QUANTISED {
                        let (influences, handles, values) =
                            container::read_quantised_weights(&c, n, h)?.dequantise();
                        let sparse = WeightStore::Sparse {
                            influences,
                            handles,
                            values,
                        };
                        // Blending K matrices a vertex beats the dense gemm only for K well
                        // below h (measured: K = 8 of 30 breaks even).
                        if 4 * influences > h {
                            WeightStore::Dense(sparse.view().to_dense(n, h))
                        } else {
                            sparse
                        }
                    } else {
                        WeightStore::Dense(container::f32_values(&c, &c.decompress(0, 4 * n * h)?)?)
                    });
                }
                TRIC if triangles.is_none() && header.triangles > 0 => {
                    triangles = Some(container::read_triangles(&c, header.triangles, n)?);
                }
                TOPO if triangles.is_none() && header.triangles > 0 => {
                    let raw = c.decompress(0, 12 * header.triangles)?;
                    let t: Vec<[u32; 3]> = raw
                        .chunks_exact(12)
                        .map(|b| {
                            std::array::from_fn(|k| {
                                u32::from_le_bytes(b[4 * k..4 * k + 4].try_into().unwrap())
                            })
                        })
                        .collect();
                    if t.iter().flatten().any(|&k| k as usize >= n) {
                        return Err(c.malformed("triangle index out of range"));
                    }
                    triangles = Some(t);
                }
                _ => Self::other(&c)?,
            }
        }
        Ok(Decoder {
            chunks,
            header,
            rest: rest.unwrap_or_default(),
            weights: weights.unwrap_or(WeightStore::Dense(Vec::new())),
            triangles,
            group: Vec::new(),
            group_first: 0,
            next: 0,
            finished: false,
            scratch: vec![[0f32; 12]; h],
        })
    }

    /// Skips an ancillary chunk, refuses an unexpected critical one.
    fn other(c: &Chunk) -> Result<(), ContainerError> {
        if c.is_critical() {
            if [container::HEAD, REST, WGHT, GRUP, FEND].contains(&c.kind) {
                Err(c.malformed("chunk out of order"))
            } else {
                Err(ContainerError::UnknownCritical {
                    chunk: c.name(),
                    offset: c.offset,
                })
            }
        } else {
            Ok(())
        }
    }

    /// The header: N, P, h, group size, timing, version.
    pub fn header(&self) -> &Header {
        &self.header
    }

    /// Rest positions (N).
    pub fn rest(&self) -> &[[f32; 3]] {
        &self.rest
    }

    /// The weights: dense N x h (coding 0, or quantised with K > h / 4 influences) or K
    /// influences per vertex (quantised, K <= h / 4, where the sparse skinning is faster);
    /// [`Weights::to_dense`] gives the dense matrix either way.
    pub fn weights(&self) -> Weights<'_> {
        self.weights.view()
    }

    /// Triangles, when the file carries them.
    pub fn triangles(&self) -> Option<&[[u32; 3]]> {
        self.triangles.as_deref()
    }

    /// Index of the frame the next call hands out.
    pub fn position(&self) -> usize {
        self.next
    }

    /// Reads chunks until the group holding frame `self.next` is in hand (or the end).
    fn load_group(&mut self) -> Result<bool, ContainerError> {
        let h = self.header.handles;
        loop {
            if self.finished {
                return Ok(false);
            }
            let c = self.chunks.next_chunk()?;
            match c.kind {
                GRUP => {
                    let field = |k: usize| {
                        c.payload
                            .get(4 * k..4 * k + 4)
                            .map(|b| u32::from_le_bytes(b.try_into().unwrap()) as usize)
                            .ok_or_else(|| c.malformed("payload too short"))
                    };
                    let (first, count) = (field(0)?, field(1)?);
                    if count == 0
                        || count > self.header.frames_per_group
                        || first + count > self.header.frames
                    {
                        return Err(c.malformed(format!("group of {count} frames from {first}")));
                    }
                    let expected = self.group_first + self.group.len() / h;
                    if first != expected {
                        return Err(c.malformed(format!(
                            "group starts at frame {first}, expected {expected}"
                        )));
                    }
                    self.group = if self.header.codings.matrices == CODING_QUANTISED {
                        container::read_quantised_group(&c, h, count)?
                    } else {
                        let raw = c.decompress(8, 48 * h * count)?;
                        let v = container::f32_values(&c, &raw)?;
                        v.chunks_exact(12).map(|m| m.try_into().unwrap()).collect()
                    };
                    self.group_first = first;
                    return Ok(true);
                }
                FEND => {
                    self.finished = true;
                    if self.next < self.header.frames {
                        return Err(c.malformed(format!(
                            "the stream ends after frame {} of {}",
                            self.next, self.header.frames
                        )));
                    }
                    return Ok(false);
                }
                INDX => {}
                _ => Self::other(&c)?,
            }
        }
    }

    /// After the last frame: reads on to `FEND`, so a stream cut or corrupted after its last
    /// group is still reported.
    fn finish(&mut self) -> Result<(), ContainerError> {
        while !self.finished {
            let c = self.chunks.next_chunk()?;
            match c.kind {
                FEND => self.finished = true,
                INDX => {}
                _ => Self::other(&c)?,
            }
        }
        Ok(())
    }

    /// Copies the next frame's h matrices (12 f32 each, row-major 3x4) into `matrices` and
    /// returns the frame's index, or `None` after the last frame.
    ///
    /// # Panics
    /// When `matrices.len() != h`.
    pub fn next_handles(
        &mut self,
        matrices: &mut [Affine],
    ) -> Result<Option<usize>, ContainerError> {
        let h = self.header.handles;
        assert_eq!(matrices.len(), h, "the buffer must hold h matrices");
        if self.next >= self.header.frames {
            self.finish()?;
            return Ok(None);
        }
        let in_hand =
            self.next >= self.group_first && (self.next - self.group_first) * h < self.group.len();
        if !in_hand && !self.load_group()? {
            return Ok(None);
        }
        let k = (self.next - self.group_first) * h;
        matrices.copy_from_slice(&self.group[k..k + h]);
        self.next += 1;
        Ok(Some(self.next - 1))
    }

    /// Skins the next frame into `positions` (N) and returns its index, or `None` after the
    /// last frame.
    ///
    /// # Panics
    /// When `positions.len() != N`.
    pub fn next_frame(
        &mut self,
        positions: &mut [[f32; 3]],
    ) -> Result<Option<usize>, ContainerError> {
        assert_eq!(
            positions.len(),
            self.header.vertices,
            "the buffer must hold N positions"
        );
        let mut matrices = std::mem::take(&mut self.scratch);
        let next = self.next_handles(&mut matrices);
        if let Ok(Some(_)) = next {
            skin(&self.rest, self.weights.view(), &matrices, positions);
        }
        self.scratch = matrices;
        next
    }
}

impl<R: Read + Seek> Decoder<R> {
    /// Makes `frame` the next frame handed out, through the trailing index (read once) or, in
    /// a file without one, by scanning chunk headers.
    pub fn seek(&mut self, frame: usize) -> Result<(), ContainerError> {
        if frame >= self.header.frames {
            return Err(ContainerError::Limit {
                field: "seek frame",
                value: frame as u64,
                limit: self.header.frames as u64 - 1,
            });
        }
        let g = self.header.frames_per_group;
        let first = frame / g * g;
        let offset = self.group_offset(first)?;
        self.chunks.seek_to(offset)?;
        self.group.clear();
        self.group_first = first;
        self.next = frame;
        self.finished = false;
        Ok(())
    }

    /// Offset of the `GRUP` chunk starting at frame `first`, from the index.
    fn group_offset(&mut self, first: usize) -> Result<u64, ContainerError> {
        let resume = self.chunks.offset();
        let end = self
            .chunks
            .get_mut()
            .seek(std::io::SeekFrom::End(-20))
            .map_err(|source| ContainerError::Io { offset: 0, source })?;
        self.chunks.seek_to(end)?;
        let fend = self.chunks.next_chunk()?;
        if fend.kind != FEND || fend.payload.len() != 8 {
            self.chunks.seek_to(resume)?;
            return Err(fend.malformed("no FEND chunk at the end: the file cannot be seeked"));
        }
        let index_offset = u64::from_le_bytes(fend.payload[..8].try_into().unwrap());
        self.chunks.seek_to(index_offset)?;
        let index = self.chunks.next_chunk()?;
        if index.kind != INDX {
            return Err(index.malformed("FEND does not point at an indx chunk"));
        }
        let count = index
            .payload
            .get(..4)
            .map(|b| u32::from_le_bytes(b.try_into().unwrap()) as usize);
        let count = count.ok_or_else(|| index.malformed("payload too short"))?;
        if index.payload.len() != 4 + 12 * count {
            return Err(index.malformed("length does not match its count"));
        }
        for e in index.payload[4..].chunks_exact(12) {
            if u32::from_le_bytes(e[..4].try_into().unwrap()) as usize == first {
                return Ok(u64::from_le_bytes(e[4..].try_into().unwrap()));
            }
        }
        Err(index.malformed(format!("no group starts at frame {first}")))
    }
}
