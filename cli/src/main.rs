//! The `flatskin` command line.

mod memory;
mod output;

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{Context, Result, bail};
use clap::{Args, Parser, Subcommand};
use flatskin::container::PositionCoding;
use flatskin::fit::{FitParams, Progress, RestPose, Stage};
use flatskin::formats::{self, FrameStorage, Input, MddRestFrame, ReadOptions, UpAxis};
use flatskin::pipeline::{self, Coded, EncodeSettings, Note, Strategy};
use flatskin::{Animation, Quantisation, metrics, rate};
use indicatif::{ProgressBar, ProgressStyle};
use serde_json::json;

use output::Writes;

/// Mesh-animation compression by Linear Blend Skinning.
#[derive(Parser)]
#[command(name = "flatskin", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Describe an animation (vertices, frames, faces, bounds, timing, size) or a .fsk file
    /// (header, chunk table, sizes, bpfv).
    Info {
        #[command(flatten)]
        input: InputArgs,
        /// Print one JSON object instead of text.
        #[arg(long)]
        json: bool,
        /// No notes or warnings on stderr (errors still).
        #[arg(long, short)]
        quiet: bool,
    },
    /// Measure the error of a decoded animation against a reference (E_RMS, KG, ...).
    Eval {
        /// Reference: a clip folder, or a .pc2/.mdd file or OBJ sequence (see --rest).
        reference: PathBuf,
        /// Decoded frames: a .fsk (decoded here), or .pc2, .mdd or an OBJ sequence, in the
        /// reference's vertex order.
        decoded: PathBuf,
        /// Rest mesh of the reference (its bounding-box diagonal normalises the errors).
        #[arg(long)]
        rest: Option<PathBuf>,
        /// Compressed size in bytes, to report bpfv.
        #[arg(long, conflicts_with = "file")]
        bytes: Option<u64>,
        /// Compressed file whose size gives bpfv.
        #[arg(long)]
        file: Option<PathBuf>,
        #[command(flatten)]
        read: ReadArgs,
        /// Print one JSON object instead of text.
        #[arg(long)]
        json: bool,
        /// No notes or warnings on stderr (errors still).
        #[arg(long, short)]
        quiet: bool,
    },
    /// Fit a Linear Blend Skinning rig and write its reconstruction of every frame.
    Fit {
        #[command(flatten)]
        input: InputArgs,
        /// Output for the reconstructed frames: .pc2, .mdd, a %d pattern or a folder.
        #[arg(short, long)]
        output: PathBuf,
        #[command(flatten)]
        fit: FitArgs,
        /// Print one JSON object (on stdout) instead of the text summary.
        #[arg(long)]
        json: bool,
        /// No messages but errors (no progress, notes or summary).
        #[arg(long, short)]
        quiet: bool,
        /// Print every iteration's E_RMS and elapsed time to stderr.
        #[arg(long)]
        trace: bool,
    },
    /// Fit a rig and write it as a .fsk container; errors are measured by decoding the file.
    Encode {
        #[command(flatten)]
        input: InputArgs,
        /// The .fsk file to write.
        #[arg(short, long)]
        output: PathBuf,
        #[command(flatten)]
        fit: FitArgs,
        /// Frames per group, 1..=4096 (each group decodes on its own; smaller groups seek
        /// finer and stream sooner) [default: 16 for a rig, 64 with a position layer, whose
        /// frames predict from earlier ones of their group].
        #[arg(long, value_parser = clap::value_parser!(u32).range(1..=4096))]
        group: Option<u32>,
        #[command(flatten)]
        coding: CodingArgs,
        /// Print one JSON object (on stdout) instead of the text summary.
        #[arg(long)]
        json: bool,
        /// No messages but errors (no progress, notes or summary).
        #[arg(long, short)]
        quiet: bool,
    },
    /// Decode a .fsk file (or - for standard input) to .abc, .usdc, .usda, .pc2, .mdd or an
    /// OBJ sequence (or - for standard output).
    Decode {
        /// The .fsk file, or - to read standard input.
        input: PathBuf,
        /// Output: .abc (Alembic), .usdc or .usd (USD, binary) or .usda (USD text) (meshes,
        /// UVs, normals, colours, materials and textures), .pc2, .mdd, an OBJ sequence pattern with %d, a folder, or
        /// - to write PC2 (or MDD, with --format) to standard output.
        #[arg(short, long)]
        output: PathBuf,
        /// The format written to standard output (`-o -`): pc2 or mdd [default: pc2].
        #[arg(long, value_enum)]
        format: Option<StreamFormat>,
        /// Print one JSON object (on stdout; not with `-o -`) instead of the text summary.
        #[arg(long)]
        json: bool,
        /// No messages but errors.
        #[arg(long, short)]
        quiet: bool,
        /// Only frames A to B-1 (a half-open range A..B, as Rust writes it; A.. or ..B), found
        /// by seeking.
        #[arg(long, value_parser = parse_range)]
        frames: Option<FrameRange>,
        /// Only the track of this name (see `flatskin info`), at its own timing. An Alembic
        /// or USD file holds one track: the first, unless this names another.
        #[arg(long, conflicts_with = "frames")]
        track: Option<String>,
    },
    /// Rate-distortion sweep: flatskin at several handle counts, sparsities and precisions,
    /// and the baselines, on every clip; writes DIR/rd.csv and DIR/CLIP.svg.
    Rd {
        /// Clip folders (mesh.obj + frames.pc2, ...) or frames files (.pc2, .mdd, .abc,
        /// .usd, .gltf, ...).
        #[arg(required = true)]
        inputs: Vec<PathBuf>,
        #[command(flatten)]
        read: ReadArgs,
        /// Output folder.
        #[arg(short, long)]
        output: PathBuf,
        /// Handle counts to fit, comma-separated.
        #[arg(long, short = 'H', value_delimiter = ',', default_values_t = flatskin_rd::Sweep::default().handles)]
        handles: Vec<usize>,
        /// Influences per vertex of the closed-loop rigs.
        #[arg(long, value_delimiter = ',', default_values_t = flatskin_rd::Sweep::default().influences)]
        influences: Vec<usize>,
        /// No progress messages.
        #[arg(long, short)]
        quiet: bool,
        /// Print one JSON object (on stdout: the files written and the point count) instead
        /// of the text lines.
        #[arg(long)]
        json: bool,
    },
    /// Export a .fsk rig as glTF 2.0 (.glb or .gltf): a skinned mesh, its skin and one
    /// animation with a key per frame, for engines and DCC tools. Needs at most 8 influences
    /// per vertex (encode with --influences 4 for most engines, or 8).
    Export {
        /// The .fsk file.
        input: PathBuf,
        /// The .glb (binary) or .gltf (JSON, buffer embedded) file to write.
        #[arg(short, long)]
        output: PathBuf,
        /// Print one JSON object (on stdout) instead of the text summary.
        #[arg(long)]
        json: bool,
        /// No messages but errors.
        #[arg(long, short)]
        quiet: bool,
    },
    /// Convert between .pc2, .mdd and OBJ sequences (chosen by the output's name).
    Convert {
        #[command(flatten)]
        input: InputArgs,
        /// Output: .abc (Alembic), .usdc or .usd (USD, binary), .usda (USD text), .pc2, .mdd,
        /// an OBJ sequence pattern with %d (frame_%04d.obj) or a folder.
        #[arg(short, long)]
        output: PathBuf,
        /// Print one JSON object (on stdout) instead of the text summary.
        #[arg(long)]
        json: bool,
        /// No messages but errors.
        #[arg(long, short)]
        quiet: bool,
    },
}

/// What `decode -o -` writes.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
enum StreamFormat {
    /// Point Cache 2.
    Pc2,
    /// MDD.
    Mdd,
}

/// How a command reports: text on stderr, one JSON object on stdout, or nothing but errors.
#[derive(Clone, Copy, Debug)]
struct Report {
    json: bool,
    quiet: bool,
}

impl Report {
    /// Says `text` on stderr unless quiet or JSON.
    fn say(self, text: impl std::fmt::Display) {
        if !self.quiet && !self.json {
            eprintln!("{text}");
        }
    }

    /// Prints `value` on stdout when JSON was asked for.
    fn json(self, value: serde_json::Value) {
        if self.json {
            println!("{value}");
        }
    }
}

/// Opens an input file, with the library's wording for what the system refused ("not
/// found", ...).
fn open_input(path: &Path) -> Result<std::fs::File> {
    std::fs::File::open(path).map_err(|error| {
        anyhow::Error::new(formats::FormatError::Io {
            path: path.to_path_buf(),
            error,
        })
    })
}

/// Parameters of the fit.
#[derive(Args, Clone)]
struct FitArgs {
    /// Number of handles h [default: 16; rate control chooses it (see --candidates)].
    #[arg(long, short = 'H', value_parser = clap::value_parser!(u32).range(1..=4096))]
    handles: Option<u32>,
    /// Cap on local/global iterations [default: 1.3e8 / (N h^2), clamped to 20..=200; for a
    /// sparse fit (--influences, --transform): h sqrt(min(P, 256) / K) / 4, for rigid and
    /// similarity handles at least 3e8 / (N P h), clamped to 20..=300].
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..))]
    iterations: Option<u32>,
    /// Stop when an iteration lowers the energy by less than this fraction (>= 0).
    #[arg(long, default_value_t = FitParams::default().tolerance, value_parser = non_negative)]
    tolerance: f64,
    /// Weigh vertices by the smallest eigenvalue of their Gram matrix (HIS's s_i).
    #[arg(long)]
    vertex_weighting: bool,
    /// Plain alternation, without Anderson acceleration.
    #[arg(long)]
    no_acceleration: bool,
    /// Use this frame (0-based) as the rig's starting rest pose instead of the rest mesh.
    #[arg(long)]
    rest_frame: Option<usize>,
    /// Keep the rest pose fixed (by default it is optimised with weights and handles).
    #[arg(long)]
    fixed_rest: bool,
    /// At most this many weights per vertex: `all` (every handle: dense weights, the flat
    /// intersection fit) or K in 1..=255, fitted as a sparse rig (clustering, then
    /// alternating K-sparse weights and handles; engines play K <= 4, or 8 in two sets).
    /// [default: all; for an animated glTF asset its skin's own count when at most 8, else 4,
    /// so that `export` can write the file]
    #[arg(long)]
    influences: Option<flatskin::Influences>,
    /// Handle kind: affine (any 3x4 matrix), similarity (rotation, uniform scale,
    /// translation) or rigid (rotation, translation: what TRS animation carries exactly).
    /// Similarity and rigid take the sparse fit.
    #[arg(long, default_value = "affine")]
    transform: flatskin::Transform,
}

/// A finite number >= 0.
fn non_negative(s: &str) -> std::result::Result<f64, String> {
    match s.parse::<f64>() {
        Ok(x) if x.is_finite() && x >= 0.0 => Ok(x),
        _ => Err(format!("{s:?} is not a finite number >= 0")),
    }
}

/// A finite number > 0.
fn positive(s: &str) -> std::result::Result<f64, String> {
    match s.parse::<f64>() {
        Ok(x) if x.is_finite() && x > 0.0 => Ok(x),
        _ => Err(format!("{s:?} is not a finite number > 0")),
    }
}

/// A handle count for --candidates, >= 1.
fn handle_count(s: &str) -> std::result::Result<usize, String> {
    match s.parse::<usize>() {
        Ok(h @ 1..=4096) => Ok(h),
        _ => Err(format!("{s:?} is not a handle count in 1..=4096")),
    }
}

impl FitArgs {
    /// The fit's parameters (the `fit` command): the handles and influences given, else
    /// the library's defaults.
    fn params(&self) -> FitParams {
        self.settings(Strategy::Automatic).fit_params()
    }

    /// The encode settings these arguments ask for with `strategy`.
    fn settings(&self, strategy: Strategy) -> EncodeSettings {
        EncodeSettings {
            handles: self.handles.map(|h| h as usize),
            influences: self.influences,
            fit: FitParams {
                max_iterations: self.iterations.map(|i| i as usize),
                tolerance: self.tolerance,
                vertex_weighting: self.vertex_weighting,
                acceleration: !self.no_acceleration,
                rest_pose: self.rest_frame.map_or(RestPose::Input, RestPose::Frame),
                rest_update: !self.fixed_rest,
                transform: self.transform,
                ..FitParams::default()
            },
            strategy,
            ..EncodeSettings::default()
        }
    }
}

/// How the rig is coded.
#[derive(Args)]
struct CodingArgs {
    /// Store everything as 32-bit floats (dense weights; the paper's convention).
    #[arg(long, conflicts_with_all = ["target_erms", "target_bpfv", "weight_bits", "rest_bits", "matrix_bits", "open_loop"])]
    lossless: bool,
    /// Weight precision in bits, 1..=24 (weights are multiples of 2^-bits and sum exactly to
    /// one; past 16 bits the file needs a 1.3 decoder) [default: automatic: the coarsest of
    /// 12..=20 bits, with rest and matrices two and one bits finer, whose decoded E_RMS is
    /// within 1.2x of the float rig's].
    #[arg(long, value_parser = clap::value_parser!(u8).range(1..=24))]
    weight_bits: Option<u8>,
    /// Rest-pose grid, 0..=24: 2^bits steps across the largest extent of the rest pose (0:
    /// keep it in f32) [default: automatic; 13 with an explicit --weight-bits].
    #[arg(long, value_parser = clap::value_parser!(u8).range(0..=24))]
    rest_bits: Option<u8>,
    /// Matrix precision, 1..=24: translation step = rest diagonal / 2^bits [default:
    /// automatic; 13 with an explicit --weight-bits].
    #[arg(long, value_parser = clap::value_parser!(u8).range(1..=24))]
    matrix_bits: Option<u8>,
    /// Round only (no refit of the matrices after quantising weights and rest); by default
    /// both are tried and the lower error kept.
    #[arg(long)]
    open_loop: bool,
    /// Rate control: the smallest file with E_RMS at most this (>= 0), at any rate: a rig,
    /// the positions on a grid (a position layer), or both (picks handles, precisions and the
    /// grid); 0 keeps the float32 positions bit for bit (lossless).
    #[arg(long, conflicts_with = "target_bpfv", value_parser = non_negative)]
    target_erms: Option<f64>,
    /// Rate control: the lowest E_RMS within this many bits per vertex per frame (whole
    /// file, > 0), as --target-erms chooses.
    #[arg(long, value_parser = positive)]
    target_bpfv: Option<f64>,
    /// Every decoded vertex within this percent of the rest pose's bounding-box diagonal of
    /// its input position (>= 0), by construction: the positions on a grid fine enough,
    /// checked by decoding (0: the float32 positions bit for bit). With --target-erms, both
    /// hold.
    #[arg(long, conflicts_with_all = ["target_bpfv", "lossless"], value_parser = non_negative)]
    max_error: Option<f64>,
    /// Handle counts rate control tries [default: 6, 10, 16, 24, 32, 48, 64, 80, 96, 128, 160,
    /// 192, 256, 320, 384, 512, within the clip's limits: at most N, 3P and past 64 N/20].
    #[arg(long, value_delimiter = ',', value_parser = handle_count)]
    candidates: Option<Vec<usize>>,
    /// How a position layer (--target-erms and --target-bpfv at high rates, --max-error) codes
    /// its residuals.
    #[arg(long, value_enum, default_value_t = LayerCoding::Range)]
    position_coding: LayerCoding,
}

/// `--position-coding`: `format-spec.md` section 4.2.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
enum LayerCoding {
    /// One range-coded stream a group (format 1.2): the smallest files, read by every
    /// player since 1.2.
    Range,
    /// Segments of rANS tokens, a fixed work a vertex (format 1.7): decodes 3 to 7 times
    /// faster, and on two threads, for files 1 to 5 per cent larger.
    Segmented,
    /// Segments of rANS tokens as players of format 1.6 read them (codings 3 and 4).
    #[value(name = "segmented-1.6")]
    Segmented16,
}

impl CodingArgs {
    /// The strategy these flags ask for.
    fn strategy(&self) -> Strategy {
        let fixed = Quantisation::default();
        if let Some(percent) = self.max_error {
            Strategy::MaxError {
                percent,
                erms: self.target_erms,
            }
        } else if let Some(e) = self.target_erms {
            Strategy::TargetErms(e)
        } else if let Some(b) = self.target_bpfv {
            Strategy::TargetBpfv(b)
        } else if self.lossless {
            Strategy::Lossless
        } else if self.open_loop || self.explicit_precision() {
            Strategy::Fixed {
                weight_bits: self.weight_bits.unwrap_or(fixed.weight_bits),
                rest_bits: self.rest_bits.unwrap_or(fixed.rest_bits),
                matrix_bits: self.matrix_bits.unwrap_or(fixed.matrix_bits),
                open_loop: self.open_loop,
            }
        } else {
            Strategy::Automatic
        }
    }

    /// True when any precision was given: encode exactly at it (else automatic precision).
    fn explicit_precision(&self) -> bool {
        self.weight_bits.is_some() || self.rest_bits.is_some() || self.matrix_bits.is_some()
    }
}

/// Where the animation comes from.
#[derive(Args)]
struct InputArgs {
    /// Clip folder (mesh.obj + frames.pc2, frames.mdd or frames/), or a .pc2, .mdd, .abc,
    /// .gltf, .glb, .usd, .usda or .usdc file, or an OBJ sequence (folder, glob or %d
    /// pattern).
    input: Option<PathBuf>,
    /// Rest mesh (OBJ); without one, the first frame is the rest pose.
    #[arg(long)]
    rest: Option<PathBuf>,
    /// Frames file (.pc2, .mdd, .abc, .gltf, .glb, .usd, .usda, .usdc or an OBJ sequence),
    /// instead of INPUT (with --rest for its rest mesh).
    #[arg(long, conflicts_with = "input", value_name = "FILE")]
    frames_file: Option<PathBuf>,
    #[command(flatten)]
    read: ReadArgs,
}

#[derive(Args)]
struct ReadArgs {
    /// Drop the extra rest block that older Blender MDD exporters wrote before the frames.
    #[arg(long)]
    mdd_skip_rest: bool,
    /// Swap Y and Z of every frame: a mirror, for files an old exporter wrote with the two
    /// swapped (to change the up axis, use --up).
    #[arg(long)]
    swap_yz: bool,
    /// Rotate the positions to this up axis: from the axis the file declares (Alembic, glTF:
    /// Y), or for PC2, MDD and OBJ (which declare none) from the other one. Without it,
    /// coordinates stay as stored.
    #[arg(long, value_enum)]
    up: Option<Up>,
    /// The mesh to read from an Alembic, USD or glTF file holding several (its name or
    /// /path); default: every mesh that moves, merged into one.
    #[arg(long)]
    object: Option<String>,
    /// The glTF animation to play: its name or index, or `all` for every one at once (Blender
    /// writes one per action); default: the first.
    #[arg(long)]
    animation: Option<String>,
    /// The memory this command may use: a size (512M, 8G), `auto` (the memory available, or
    /// the control group's limit when lower) or `none`. When an encode of the frames (about
    /// 3x their size) would not fit, PC2 and MDD frames are read through a map of the file
    /// (MDD and turned axes: of a converted copy in TMPDIR) instead of into memory, and read
    /// again on each pass. 0 always maps.
    #[arg(long, default_value = "auto", value_parser = memory::parse)]
    memory_limit: memory::Limit,
}

/// An up axis on the command line.
#[derive(Clone, Copy, Debug, clap::ValueEnum)]
enum Up {
    /// Y up (Alembic, glTF, Maya).
    Y,
    /// Z up (Blender, 3ds Max, Unreal).
    Z,
}

impl ReadArgs {
    fn options(&self) -> ReadOptions {
        ReadOptions {
            mdd_rest_frame: if self.mdd_skip_rest {
                MddRestFrame::Skip
            } else {
                MddRestFrame::Keep
            },
            swap_yz: self.swap_yz,
            up: self.up.map(|u| match u {
                Up::Y => UpAxis::Y,
                Up::Z => UpAxis::Z,
            }),
            object: self.object.clone(),
            animation: self.animation.clone(),
            frames: FrameStorage::Memory,
        }
    }
}

impl InputArgs {
    fn input(&self) -> Result<Input> {
        match (&self.input, &self.frames_file) {
            (Some(p), None) | (None, Some(p)) => Ok(Input::from_path(p, self.rest.as_deref())),
            (None, None) => bail!("no input: give a clip folder, a frames file, or --frames-file"),
            (Some(_), Some(_)) => bail!("give either INPUT or --frames-file, not both"),
        }
    }

    fn load(&self, quiet: bool) -> Result<Animation> {
        Ok(self.load_with_notes(quiet)?.into_animation())
    }

    /// The animation with what the reader saw (its notes printed unless `quiet`).
    fn load_with_notes(&self, quiet: bool) -> Result<formats::LoadedAnimation> {
        load(&self.input()?, &self.read, quiet)
    }

    /// Checks `output` against this input before any work (see [`output::check`]); returns
    /// the input's files, to check an OBJ sequence's file names once the frames are known.
    fn check_output(&self, output: &Path, writes: Writes) -> Result<Vec<PathBuf>> {
        let files = output::input_files(&self.input()?)?;
        output::check(output, writes, &files)?;
        Ok(files)
    }

    /// The input as the user named it, for messages.
    fn name(&self) -> String {
        self.input
            .as_ref()
            .or(self.frames_file.as_ref())
            .map_or_else(String::new, |p| p.display().to_string())
    }
}

/// Reads `input`, printing the reader's notes on stderr unless `quiet` (`--quiet`, `--json`).
fn load(input: &Input, read: &ReadArgs, quiet: bool) -> Result<formats::LoadedAnimation> {
    let mut options = read.options();
    options.frames = frame_storage(input, read);
    let loaded = formats::load_animation(input, &options).map_err(flag_words)?;
    for note in loaded.notes().iter().filter(|_| !quiet) {
        eprintln!("note: {}", note_words(note));
    }
    Ok(loaded)
}

/// A read option as its flag.
fn flag(option: formats::ReadOption) -> Option<&'static str> {
    use formats::ReadOption;
    Some(match option {
        ReadOption::Animation => "--animation",
        ReadOption::Object => "--object",
        ReadOption::Up => "--up",
        ReadOption::MddRestFrame => "--mdd-skip-rest",
        _ => return None,
    })
}

/// A reader's note in the command line's words: its hint names the flag.
fn note_words(note: &formats::ReadNote) -> String {
    use formats::Hint;
    match note.hint() {
        Some(Hint::PicksOne(o)) if let Some(f) = flag(o) => {
            format!("{}; {f} NAME reads one", note.text())
        }
        Some(Hint::ChangesNothing(o)) if let Some(f) = flag(o) => {
            format!("{}; {f} changes nothing", note.text())
        }
        Some(Hint::SkipsRestFrame(o)) if let Some(f) = flag(o) => {
            format!("{}; {f} skips the rest frame", note.text())
        }
        _ => note.to_string(),
    }
}

/// A reader's error in the command line's words: a read option named as its flag.
fn flag_words(e: formats::FormatError) -> anyhow::Error {
    use formats::{FormatError, Problem};
    if let FormatError::Invalid {
        path,
        problem: Problem::OptionNotApplicable { option, detail },
    } = &e
    {
        let Some(flag) = flag(*option) else {
            return e.into();
        };
        return anyhow::anyhow!("{}: {flag}: {detail}", path.display());
    }
    e.into()
}

/// Where to keep the frames: mapped when an encode of them (about
/// [`memory::ENCODE_FACTOR`] times their size) would not fit in the memory limit.
fn frame_storage(input: &Input, read: &ReadArgs) -> FrameStorage {
    let Some((limit, source)) = memory::resolve(read.memory_limit) else {
        return FrameStorage::Memory;
    };
    let Ok((_, frames)) = input.resolve() else {
        return FrameStorage::Memory;
    };
    let size = size_on_disk(input);
    if size.saturating_mul(memory::ENCODE_FACTOR) <= limit {
        return FrameStorage::Memory;
    }
    let kind = formats::CacheKind::of(&frames);
    let mappable = matches!(kind, Ok(formats::CacheKind::Pc2 | formats::CacheKind::Mdd));
    eprintln!(
        "note: {}: {} MiB on disk; an encode holds about {}x that, more than {source} \
         ({} MiB){}",
        frames.display(),
        size >> 20,
        memory::ENCODE_FACTOR,
        limit >> 20,
        if mappable {
            ": the frames are read through a map of the file, not into memory"
        } else {
            ""
        }
    );
    let spool_dir = std::env::temp_dir();
    let spooled = matches!(kind, Ok(formats::CacheKind::Mdd)) || read.up.is_some() || read.swap_yz;
    if mappable && spooled && memory::is_in_memory(&spool_dir) {
        eprintln!(
            "note: the converted copy of the frames goes to {}, a file system kept in memory: \
             set TMPDIR to a folder on disk",
            spool_dir.display()
        );
    }
    FrameStorage::Mapped { spool_dir }
}

/// Bytes on disk of a file, or of all files a sequence or folder names.
fn size_on_disk(input: &Input) -> u64 {
    let Ok((rest, frames)) = input.resolve() else {
        return 0;
    };
    let file_size = |p: &Path| std::fs::metadata(p).map(|m| m.len()).unwrap_or(0);
    let frames_size = match formats::sequence::list_sequence(&frames) {
        Ok(files) if !frames.is_file() => files.iter().map(|f| file_size(&f.path)).sum(),
        _ => file_size(&frames),
    };
    frames_size + rest.as_deref().map_or(0, file_size)
}

fn is_fsk(path: &Path) -> bool {
    let mut magic = [0u8; 8];
    path.is_file()
        && std::fs::File::open(path)
            .and_then(|mut f| std::io::Read::read_exact(&mut f, &mut magic))
            .is_ok()
        && magic == flatskin::player::header::SIGNATURE
}

/// A `.fsk` by its name (even damaged: its errors then speak of .fsk) or by its signature.
fn names_fsk(path: &Path) -> bool {
    path.extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("fsk"))
        || is_fsk(path)
}

/// Every frame of a `.fsk` file, decoded: N and the positions (P x N).
fn decode_all(path: &Path) -> Result<(usize, Vec<[f32; 3]>)> {
    let file = open_input(path)?;
    let name = || path.display().to_string();
    let mut d = flatskin::Decoder::with_options(
        std::io::BufReader::new(file),
        flatskin::Limits::none().into(),
    )
    .with_context(name)?;
    let n = d.header().vertices();
    let mut frame = vec![[0f32; 3]; n];
    let mut positions = Vec::new();
    while d.next_frame(&mut frame).with_context(name)?.is_some() {
        positions.extend_from_slice(&frame);
    }
    Ok((n, positions))
}

/// A file's tracks, meshes, attributes, materials and images, for `info`.
fn asset_json(asset: &flatskin::player::Asset) -> serde_json::Value {
    use flatskin::player::{ImageData, TrackTiming};
    let tracks: Vec<_> = asset
        .tracks()
        .iter()
        .map(|t| {
            let rate = match t.timing() {
                TrackTiming::Uniform { fps, .. } => json!(f32_json(*fps)),
                TrackTiming::Times(_) => json!("explicit key times"),
            };
            json!({"name": t.name(), "first_frame": t.first(), "frames": t.frames(),
                "fps": rate, "start_seconds": f32_json(t.seconds(0)), "duration_seconds": f32_json(t.duration())})
        })
        .collect();
    let meshes: Vec<_> = asset.parts().map_or(Vec::new(), |parts| {
        parts
            .names()
            .iter()
            .enumerate()
            .map(|(k, name)| {
                let faces = parts
                    .face_mesh()
                    .iter()
                    .filter(|&&m| m as usize == k)
                    .count();
                json!({"name": name, "triangles": faces})
            })
            .collect()
    });
    let attributes: Vec<_> = asset
        .attributes()
        .iter()
        .map(|a| {
            json!({"name": a.name(), "kind": a.kind().name(), "components": a.components(),
                "values": a.values().len() / a.components()})
        })
        .collect();
    let materials: Vec<String> = asset
        .materials()
        .and_then(|m| serde_json::from_str::<serde_json::Value>(m).ok())
        .and_then(|m| m["materials"].as_array().cloned())
        .unwrap_or_default()
        .iter()
        .enumerate()
        .map(|(i, m)| {
            m["name"]
                .as_str()
                .map_or_else(|| format!("material {i}"), str::to_string)
        })
        .collect();
    let images: Vec<_> = asset
        .images()
        .iter()
        .map(|i| match i.data() {
            ImageData::Embedded(b) => json!({"name": i.name(), "type": i.mime(), "bytes": b.len()}),
            ImageData::External(uri) => json!({"name": i.name(), "type": i.mime(), "uri": uri}),
        })
        .collect();
    json!({"tracks": tracks, "meshes": meshes, "attributes": attributes, "materials": materials, "images": images})
}

/// Prints [`asset_json`]'s parts as `info` text.
fn print_asset(a: &serde_json::Value) {
    let list = |key: &str| a[key].as_array().cloned().unwrap_or_default();
    for t in list("tracks") {
        let rate = match t["fps"].as_f64() {
            Some(fps) => format!("{fps} fps"),
            None => "explicit key times".into(),
        };
        println!(
            "track               {}: {} frames from frame {}, {rate}, {:.3} s",
            t["name"].as_str().unwrap_or(""),
            t["frames"],
            t["first_frame"],
            t["duration_seconds"].as_f64().unwrap_or(0.0)
        );
    }
    for m in list("meshes") {
        println!(
            "mesh                {}: {} triangles",
            m["name"].as_str().unwrap_or(""),
            m["triangles"]
        );
    }
    for at in list("attributes") {
        println!(
            "attribute           {} ({}, {} components, {} values)",
            at["name"].as_str().unwrap_or(""),
            at["kind"].as_str().unwrap_or(""),
            at["components"],
            at["values"]
        );
    }
    for m in list("materials") {
        println!("material            {}", m.as_str().unwrap_or(""));
    }
    for i in list("images") {
        println!(
            "image               {} ({}, {})",
            i["name"]
                .as_str()
                .filter(|n| !n.is_empty())
                .unwrap_or("unnamed"),
            i["type"].as_str().unwrap_or(""),
            i.get("bytes")
                .map_or_else(|| i["uri"].to_string(), |b| format!("{b} bytes"))
        );
    }
}

/// `info` for a .fsk file: header, chunk table, sizes, rates.
/// A `.fsk` file's chunks as read from its start: (type, offset, payload length) each.
type ChunkTable = Vec<(String, u64, u64)>;

/// What `info` reads of a `.fsk` without decoding it.
struct Scanned {
    version: (u16, u16),
    header: flatskin::player::Header,
    table: ChunkTable,
    /// The `PGRD` payload (empty without a position layer).
    pgrd: Vec<u8>,
}

/// Reads `path`'s signature, `HEAD` and chunk table (up to `FEND`, or up to the first broken
/// chunk past `HEAD`: what was read is still shown, and the whole-file check reports it).
fn read_chunk_table(path: &Path) -> Result<Scanned> {
    use flatskin::player::{chunk, header};
    let name = || format!("{}: not a readable .fsk file", path.display());
    let mut reader = std::io::BufReader::new(open_input(path)?);
    let mut offset = 0;
    let mut start = [0u8; 12];
    chunk::read_exact_at(&mut reader, &mut start, &mut offset, &|| {
        "the signature".into()
    })
    .with_context(name)?;
    let version = header::parse_start(&start).with_context(name)?;
    let mut table = Vec::new();
    let mut head = None;
    let mut layer = Vec::new();
    loop {
        let c = match chunk::read_chunk(&mut reader, &mut offset, header::MAX_CHUNK) {
            Ok(c) => c,
            Err(_) if head.is_some() => break,
            Err(e) => return Err(e).with_context(name),
        };
        if head.is_none() {
            if c.kind() != chunk::HEAD {
                return Err(c.malformed("the first chunk must be HEAD")).with_context(name);
            }
            head =
                Some(header::Header::parse(c.payload(), version, c.offset()).with_context(name)?);
        }
        table.push((c.name().to_string(), c.offset(), c.payload().len() as u64));
        if c.kind() == chunk::PGRD {
            layer = c.payload().to_vec();
        }
        if c.kind() == chunk::FEND {
            break;
        }
    }
    Ok(Scanned {
        version,
        header: head.expect("HEAD read first"),
        table,
        pgrd: layer,
    })
}

/// "1 segment", "3 segments".
fn segments(s: u8) -> String {
    if s == 1 {
        "1 segment".into()
    } else {
        format!("{s} segments")
    }
}

fn info_fsk(path: &Path, as_json: bool) -> Result<()> {
    let bytes = open_input(path)?.metadata().map(|m| m.len()).unwrap_or(0);
    let Scanned {
        version,
        header,
        table,
        pgrd,
    } = read_chunk_table(path)?;
    let (n, p, h) = (header.vertices(), header.frames(), header.handles());
    let (c, t) = (header.codings(), header.timing());
    let layer = table.iter().any(|(t, _, _)| t == "PGRD");
    // The PGRD payload: the position coding, then (codings 3 and 4) the segments.
    let (layer_name, layer_words) = match pgrd.as_slice() {
        [1] => ("predictive-grid", "predictive grid".to_string()),
        [2] => ("float32", "float32, lossless".to_string()),
        [3, s] => (
            "predictive-grid-segmented",
            format!("predictive grid, {}", segments(*s)),
        ),
        [4, s] => (
            "float32-segmented",
            format!("float32, lossless, {}", segments(*s)),
        ),
        _ => ("unknown", "an unknown coding".to_string()),
    };
    let (asset, checked) = check_fsk(path)?;
    let described = asset_json(&asset);
    let verdict = || match &checked {
        Ok(()) => Ok(()),
        Err(e) => Err(anyhow::anyhow!(
            "{}: not a valid .fsk file: {e} (what is shown above was read before it)",
            path.display()
        )),
    };
    if as_json {
        let chunks: Vec<_> = table
            .iter()
            .map(|(t, o, l)| json!({"type": t, "offset": o, "length": l}))
            .collect();
        println!(
            "{}",
            json!({"version": format!("{}.{}", version.0, version.1), "vertices": n, "frames": p, "handles": h,
                "frames_per_group": header.frames_per_group(), "triangles": header.triangles(),
                "start_frame": f32_json(t.start_frame), "sample_rate": f32_json(t.sample_rate),
                "fps": f32_json(t.fps), "up": if header.z_up() { "Z" } else { "Y" }, "bytes": bytes, "bpfv": metrics::bpfv(bytes, n, p),
                "bpfv_his": metrics::bpfv_his(h, n, p), "chunks": chunks,
                "codings": {"weights": c.weights.name(), "matrices": c.matrices.name(),
                    "rest": c.rest.name(), "positions": if layer { layer_name } else { "none" }},
                "tracks": described["tracks"], "meshes": described["meshes"],
                "attributes": described["attributes"], "materials": described["materials"],
                "images": described["images"], "valid": checked.is_ok(),
                "error": checked.as_ref().err().map(|e| e.to_string())})
        );
        return verdict();
    }
    println!("flatskin container {}.{}", version.0, version.1);
    println!("vertices x frames   {n} x {p}");
    println!("handles             {h}");
    println!("frames per group    {}", header.frames_per_group());
    println!("triangles           {}", header.triangles());
    println!(
        "coding              weights {}, matrices {}, rest {}",
        c.weights.name(),
        c.matrices.name(),
        c.rest.name()
    );
    if layer {
        println!(
            "positions           a position layer ({layer_words}): the frames are its positions{}",
            if h == 1 {
                ""
            } else {
                ", predicted from the rig"
            }
        );
    }
    println!(
        "timing              start frame {}, sample rate {}, {} fps",
        t.start_frame, t.sample_rate, t.fps
    );
    println!(
        "up axis             {}",
        if header.z_up() { "Z" } else { "Y" }
    );
    println!(
        "size                {bytes} bytes, {:.3} bpfv ({:.3} bpfv in HIS's convention)",
        metrics::bpfv(bytes, n, p),
        metrics::bpfv_his(h, n, p)
    );
    print_asset(&described);
    print_chunk_table(&table);
    if checked.is_ok() {
        println!("check               valid: every chunk, frame, the index and FEND");
    }
    verdict()
}

/// Prints the chunk table: the group chunks' first three of each type, then their total.
fn print_chunk_table(table: &ChunkTable) {
    println!("chunks:");
    let mut groups: Vec<(&str, usize, u64)> = Vec::new();
    for (t, o, l) in table {
        if t == "GRUP" || t == "PGRP" {
            let g = match groups.iter_mut().find(|g| g.0 == t) {
                Some(g) => g,
                None => {
                    groups.push((t, 0, 0));
                    groups.last_mut().expect("pushed")
                }
            };
            g.1 += 1;
            g.2 += l + 12;
            if g.1 > 3 {
                continue;
            }
        }
        println!("  {t}  offset {o:>10}  payload {l:>10} bytes");
    }
    for (t, count, total) in groups {
        if count > 3 {
            println!("  ... {count} {t} chunks in all, {total} bytes");
        }
    }
}

/// Reads a whole `.fsk` file as a decoder does (every group's matrices, and positions with a
/// layer), to its end: its asset, and whether every rule held, the end-of-file ones included.
/// An error in the static part is this function's error; one after it is the second value.
fn check_fsk(path: &Path) -> Result<(flatskin::player::Asset, Result<(), flatskin::DecodeError>)> {
    let file = open_input(path)?;
    let reader = std::io::BufReader::new(file);
    let mut d = flatskin::Decoder::with_options(reader, flatskin::Limits::none().into())
        .with_context(|| format!("{}: not a readable .fsk file", path.display()))?;
    let mut matrices = vec![[0f32; 12]; d.header().handles()];
    let checked = loop {
        match d.next_matrices(&mut matrices) {
            Ok(Some(_)) => {}
            Ok(None) => break Ok(()),
            Err(e) => break Err(e),
        }
    };
    Ok((d.asset().clone(), checked))
}

fn info(args: &InputArgs, as_json: bool, quiet: bool) -> Result<()> {
    if let Some(p) = args.input.as_deref().filter(|p| names_fsk(p)) {
        return info_fsk(p, as_json);
    }
    let input = args.input()?;
    let a = load(&input, &args.read, quiet)?.into_animation();
    let (n, p) = (a.vertices(), a.frames());
    let rest = a.rest_bounds();
    let all = a.frame_bounds();
    let t = &a.timing();
    let raw = 12 * n as u64 * p as u64;
    let disk = size_on_disk(&input);
    if as_json {
        let v = json!({
            "vertices": n, "frames": p, "triangles": a.triangles().len(),
            "rest_bounds": {"min": f32x3_json(rest.min), "max": f32x3_json(rest.max)}, "rest_diagonal": rest.diagonal(),
            "frame_bounds": {"min": f32x3_json(all.min), "max": f32x3_json(all.max)},
            "start_frame": f32_json(t.start_frame), "sample_rate": f32_json(t.sample_rate), "fps": f32_json(t.fps),
            "duration_s": t.seconds(p.saturating_sub(1)) - t.seconds(0),
            "raw_bytes": raw, "bytes_on_disk": disk,
        });
        println!("{v}");
    } else {
        println!("vertices       {n}");
        println!("frames         {p}");
        println!("triangles      {}", a.triangles().len());
        println!("rest bounds    {rest}  (diagonal {:.6})", rest.diagonal());
        println!("frame bounds   {all}");
        println!(
            "timing         start frame {}, sample rate {}, {} fps, {:.3} s",
            t.start_frame,
            t.sample_rate,
            t.fps,
            t.seconds(p.saturating_sub(1)) - t.seconds(0)
        );
        println!(
            "raw float32    {raw} bytes ({:.1} MiB, 96 bpfv)",
            raw as f64 / 1048576.0
        );
        println!("on disk        {disk} bytes");
    }
    if a.triangles().is_empty() && !quiet {
        eprintln!(
            "warning: {} has no faces: fit and encode need them (each vertex's neighbours come \
             from its triangles); give a rest mesh with faces with --rest MESH.obj",
            args.name()
        );
    }
    Ok(())
}

fn eval(
    reference: &Path,
    decoded: &Path,
    rest: Option<&Path>,
    (bytes, file): (Option<u64>, Option<&Path>),
    read: &ReadArgs,
    report: Report,
) -> Result<()> {
    let options = read.options();
    let a = load(&Input::from_path(reference, rest), read, report.quiet)?.into_animation();
    let as_json = report.json;
    // A .fsk is decoded here (and its size gives bpfv unless told otherwise).
    let fsk = names_fsk(decoded);
    let (vertices, positions) = if fsk {
        decode_all(decoded)?
    } else {
        let d = formats::read_cache(decoded, &options)?;
        for note in d.notes.iter().filter(|_| !report.quiet) {
            eprintln!("note: {}", note_words(note));
        }
        (d.cache.vertices, d.cache.positions)
    };
    let frames = positions.len() / vertices.max(1);
    if vertices != a.vertices() || frames != a.frames() {
        bail!(
            "{}: {vertices} vertices x {frames} frames, but the reference {} has {} x {}",
            decoded.display(),
            reference.display(),
            a.vertices(),
            a.frames()
        );
    }
    let r = metrics::compare(&a, &positions)?;
    let file = file.or(fsk.then_some(decoded));
    let bytes = match (bytes, file) {
        (Some(b), _) => Some(b),
        (None, Some(f)) => Some(
            std::fs::metadata(f)
                .with_context(|| format!("{}", f.display()))?
                .len(),
        ),
        (None, None) => None,
    };
    let (n, p) = (a.vertices(), a.frames());
    if as_json {
        let mut v = json!({
            "vertices": n, "frames": p, "erms": r.erms, "erms_centered": r.erms_centered,
            "kg": r.kg, "max_err_pct_diag": r.max_err_pct_diag,
        });
        if let Some(b) = bytes {
            v["bytes"] = json!(b);
            v["bpfv"] = json!(metrics::bpfv(b, n, p));
        }
        println!("{v}");
    } else {
        println!("vertices x frames   {n} x {p}");
        println!("E_RMS               {:.4}", r.erms);
        println!("E_RMS (centered)    {:.4}", r.erms_centered);
        println!("KG error            {:.4} %", r.kg);
        println!(
            "max vertex error    {:.4} % of diagonal",
            r.max_err_pct_diag
        );
        if let Some(b) = bytes {
            println!(
                "size                {b} bytes, {:.3} bpfv",
                metrics::bpfv(b, n, p)
            );
        }
    }
    Ok(())
}

/// An Alembic archive or a USD stage (`output`) holds one animation at one rate: when there are
/// several `tracks`, the first one's name, said on stderr with the others (`what`: `track`,
/// picked by `--track`, or `animation`, by `--animation`).
fn first_of_several(
    report: Report,
    file: &str,
    output: &Path,
    tracks: &[flatskin::player::Track],
    what: &str,
) -> Option<String> {
    let scene = matches!(
        formats::CacheKind::of_output(output),
        Ok(formats::CacheKind::Alembic | formats::CacheKind::Usd)
    );
    if !scene || tracks.len() < 2 {
        return None;
    }
    let others: Vec<&str> = tracks[1..].iter().map(|t| t.name()).collect();
    report.say(format_args!(
        "{file}: writing {what} {:?}, the first of {} (the others: {}; --{what} NAME picks one)",
        tracks[0].name(),
        tracks.len(),
        others.join(", ")
    ));
    Some(tracks[0].name().to_string())
}

fn convert(args: &InputArgs, output: &Path, report: Report) -> Result<()> {
    let inputs = args.check_output(output, Writes::Frames)?;
    let mut a = args.load(report.quiet || report.json)?;
    let tracks = a.asset().tracks();
    if let Some(first) = first_of_several(report, &args.name(), output, tracks, "animation") {
        a = a.track(&first).expect("a track the asset lists");
    }
    output::refuse_inputs(
        &output::files_written(output, a.frames(), a.timing())?,
        &inputs,
    )?;
    let written = formats::write_animation(output, &a)?;
    report.say(format_args!(
        "wrote {} frames of {} vertices to {}{}",
        a.frames(),
        a.vertices(),
        output.display(),
        if written.len() > 1 {
            format!(" ({} files)", written.len())
        } else {
            String::new()
        }
    ));
    report.json(
        json!({"input": args.name(), "output": output.display().to_string(),
        "vertices": a.vertices(), "frames": a.frames(), "files": written.len()}),
    );
    Ok(())
}

/// Progress on stderr: a spinner on a terminal, plain timed lines otherwise (a log, a pipe),
/// nothing when quiet.
struct Status {
    bar: ProgressBar,
    plain: bool,
    clock: std::time::Instant,
}

impl Status {
    fn new(quiet: bool) -> Status {
        use std::io::IsTerminal;
        let terminal = std::io::stderr().is_terminal();
        let bar = if quiet || !terminal {
            ProgressBar::hidden()
        } else {
            let b = ProgressBar::new_spinner();
            b.enable_steady_tick(std::time::Duration::from_millis(200));
            b
        };
        Status {
            bar,
            plain: !quiet && !terminal,
            clock: std::time::Instant::now(),
        }
    }

    fn say(&self, message: String) {
        if self.plain {
            eprintln!("{:8.1} s  {message}", self.clock.elapsed().as_secs_f64());
        } else {
            self.bar.set_message(message);
        }
    }

    fn finish(&self) {
        self.bar.finish_and_clear();
    }
}

/// A progress bar on stderr that follows the fit's stages (plain lines at each stage and
/// every tenth iteration without a terminal).
fn fit_progress(quiet: bool, trace: bool) -> (ProgressBar, impl FnMut(&Progress)) {
    use std::io::IsTerminal;
    let clock = std::time::Instant::now();
    let terminal = std::io::stderr().is_terminal();
    let plain = !quiet && !terminal && !trace;
    let mut last_stage = None;
    let bar = if quiet || !terminal {
        ProgressBar::hidden()
    } else {
        ProgressBar::new(0)
    };
    bar.set_style(
        ProgressStyle::with_template("{spinner} {msg:28} [{bar:30}] {pos}/{len} {elapsed}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let b = bar.clone();
    let callback = move |p: &Progress| {
        let stage = match p.stage {
            Stage::LocalFits => "one-ring fits",
            Stage::Pca => "PCA start",
            Stage::Flat => "local/global",
            Stage::Simplex => "min-volume simplex",
            Stage::Clustering => "clustering by motion",
            Stage::Sparse => "sparse alternation",
        };
        if plain
            && (last_stage != Some(p.stage) || (p.iteration > 0 && p.iteration.is_multiple_of(10)))
        {
            last_stage = Some(p.stage);
            eprintln!(
                "{:8.1} s  fit: {stage}{}{}",
                clock.elapsed().as_secs_f64(),
                if p.iteration > 0 {
                    format!(
                        ", iteration {} of at most {}",
                        p.iteration, p.max_iterations
                    )
                } else {
                    String::new()
                },
                p.erms.map_or(String::new(), |e| format!(", E_RMS {e:.4}"))
            );
        }
        if trace {
            b.suspend(|| {
                eprintln!(
                    "{:8.3} s  {stage:20} {:5}  E_RMS {}",
                    clock.elapsed().as_secs_f64(),
                    p.iteration,
                    p.erms.map_or("-".into(), |e| format!("{e:.5}"))
                )
            });
        }
        b.set_length(p.max_iterations as u64);
        b.set_position(p.iteration as u64);
        match p.erms {
            Some(e) => b.set_message(format!("{stage} E_RMS {e:.4}")),
            None => b.set_message(stage.to_string()),
        }
        b.tick();
    };
    (bar, callback)
}

/// A library note in the command line's words (its options as flags).
fn note_text(note: &Note) -> String {
    match note {
        Note::AssetDefaults { .. } => format!(
            "an animated asset: {}, so that `flatskin export` can write it (--handles and --influences change them)",
            note.defaults_taken()
        ),
        Note::InfluencesAboveHandles {
            influences,
            handles,
        } => format!(
            "--influences {influences} with {}: a vertex has at most {handles} influences",
            plural(*handles, "handle")
        ),
        Note::FewerHandles { asked, fitted } => format!(
            "{} asked, {fitted} fitted: the clip's motion supports no more (its one-ring \
             motions span a flat of {} dimensions, or every frame is the same)",
            plural(*asked, "handle"),
            fitted.saturating_sub(1)
        ),
        other => other.to_string(),
    }
}

/// Fits a rig, with a progress bar unless `quiet`.
fn fit_loaded(
    a: &Animation,
    args: &FitArgs,
    quiet: bool,
    trace: bool,
) -> Result<flatskin::fit::Fitted> {
    let params = args.params();
    if let flatskin::Influences::AtMost(k) = params.influences
        && k > params.handles
        && !quiet
    {
        let note = Note::InfluencesAboveHandles {
            influences: k,
            handles: params.handles,
        };
        eprintln!("note: {}", note_text(&note));
    }
    let (bar, mut callback) = fit_progress(quiet, trace);
    let fitted = flatskin::fit::fit_with_progress(a, &params, &mut callback)?;
    bar.finish_and_clear();
    let (fitted_handles, asked) = (fitted.report.handles, fitted.report.handles_requested);
    if fitted_handles < asked && !quiet {
        let note = Note::FewerHandles {
            asked,
            fitted: fitted_handles,
        };
        eprintln!("note: {}", note_text(&note));
    }
    Ok(fitted)
}

fn fit(
    input: &InputArgs,
    output: &Path,
    args: &FitArgs,
    as_json: bool,
    quiet: bool,
    trace: bool,
) -> Result<()> {
    let clock = std::time::Instant::now();
    let inputs = input.check_output(output, Writes::Frames)?;
    let a = input.load(quiet || as_json)?;
    output::refuse_inputs(
        &output::files_written(output, a.frames(), a.timing())?,
        &inputs,
    )?;
    let fitted = fit_loaded(&a, args, quiet || as_json, trace)?;
    let decoded = fitted.rig.skin_all();
    let cache = flatskin::Cache {
        vertices: a.vertices(),
        positions: decoded,
        timing: a.timing().clone(),
    };
    formats::write_cache(output, &cache, a.triangles())?;
    let seconds = clock.elapsed().as_secs_f64();
    let r = metrics::compare(&a, &cache.positions)?;
    let (n, p, h) = (a.vertices(), a.frames(), fitted.rig.handles());
    let rep = &fitted.report;
    if as_json {
        let v = json!({
            "vertices": n, "frames": p, "handles": h, "erms": r.erms, "erms_centered": r.erms_centered,
            "kg": r.kg, "max_err_pct_diag": r.max_err_pct_diag, "bpfv_his": metrics::bpfv_his(h, n, p),
            "seconds": seconds, "iterations": rep.iterations, "erms_flat": rep.erms_flat,
            "simplex_volume_ratio": rep.simplex_volume_ratio, "simplex_iterations": rep.simplex_iterations, "simplex_outside": rep.simplex_outside,
            "stage_seconds": {"one_ring_fits": rep.seconds[0], "pca": rep.seconds[1],
                "local_global": rep.seconds[2], "simplex": rep.seconds[3]},
        });
        println!("{v}");
    } else if !quiet {
        eprintln!(
            "fitted {} to {n} vertices x {p} frames in {seconds:.2} s ({} iterations, {} accelerated)",
            plural(h, "handle"),
            rep.iterations,
            rep.accelerated_steps
        );
        eprintln!(
            "E_RMS {:.4} (centered {:.4}), KG {:.4} %, max {:.4} % of diagonal, {:.3} bpfv (HIS convention)",
            r.erms,
            r.erms_centered,
            r.kg,
            r.max_err_pct_diag,
            metrics::bpfv_his(h, n, p)
        );
        let s = rep.seconds;
        let params = args.params();
        if params.is_sparse() {
            eprintln!(
                "sparse fit: at most {} influences, {} handles; seconds: clustering {:.2}, alternation {:.2}",
                params.influences.asked(h).min(h),
                params.transform,
                s[0],
                s[2]
            );
        } else {
            eprintln!(
                "simplex volume {:.3e} of the start simplex; E_RMS before the simplex step {:.4}",
                rep.simplex_volume_ratio, rep.erms_flat
            );
            eprintln!(
                "seconds: one-ring fits {:.2}, PCA {:.2}, local/global {:.2}, simplex {:.2}",
                s[0], s[1], s[2], s[3]
            );
        }
        eprintln!("wrote {}", output.display());
    }
    Ok(())
}

/// Settings with `handles` handles in words (the effective K; `dense` when it is every
/// handle).
fn settings_text(q: &Quantisation, handles: usize) -> String {
    let k = q.influences.count(handles);
    let rest = match q.rest_bits {
        0 => "float32 rest pose".to_string(),
        b => format!("{b}-bit rest grid"),
    };
    format!(
        "K = {k}{}, {}-bit weights, {rest}, {}-bit matrices, {}",
        if k == handles {
            " (all handles: dense)"
        } else {
            ""
        },
        q.weight_bits,
        q.matrix_bits,
        if q.closed_loop {
            "closed loop"
        } else {
            "open loop"
        }
    )
}

/// An f32 as the shortest decimal that reads back to it (0.05, not 0.05000000074505806).
fn f32_json(x: f32) -> serde_json::Value {
    json!(x.to_string().parse::<f64>().unwrap_or(x as f64))
}

/// Three f32 as [`f32_json`] values.
fn f32x3_json(v: [f32; 3]) -> serde_json::Value {
    json!(v.map(f32_json))
}

/// A refusal of the encode settings in the command line's words: a handle count given to a
/// strategy that chooses its own, as the flags that asked for both.
fn settings_in_flags(e: pipeline::PipelineError, strategy: &Strategy) -> anyhow::Error {
    let pipeline::PipelineError::HandlesChosen { handles: h, .. } = e else {
        return e.into();
    };
    // A target E_RMS given with --max-error is named first, as --target-erms alone is.
    let target = match *strategy {
        Strategy::MaxError { erms: Some(e), .. } => Some(rate::Target::Erms(e)),
        s => s.target(),
    };
    match (target, strategy) {
        (Some(target), _) => anyhow::anyhow!(
            "--handles {h} and {target}: rate control chooses the handle count; give the counts to try with --candidates (for example --candidates {h})"
        ),
        (None, Strategy::MaxError { percent, .. }) => anyhow::anyhow!(
            "--handles {h} and --max-error {percent}: the error bound is met by the positions on a grid, without a fitted rig"
        ),
        _ => e.into(),
    }
}

/// The encode pipeline's progress on stderr: the fit's bar while it runs, then a status line
/// for each step of a search; notes between them.
struct EncodeDisplay<F: FnMut(&Progress)> {
    quiet: bool,
    fit: Option<(ProgressBar, F)>,
    status: Option<Status>,
}

impl<F: FnMut(&Progress)> EncodeDisplay<F> {
    fn show(&mut self, event: pipeline::Progress, make_fit: impl FnOnce() -> (ProgressBar, F)) {
        match event {
            pipeline::Progress::Fit(p) => (self.fit.get_or_insert_with(make_fit).1)(p),
            pipeline::Progress::Note(n) => {
                self.finish_fit();
                if !self.quiet {
                    eprintln!("note: {}", note_text(n));
                }
            }
            pipeline::Progress::Step(m) => {
                self.finish_fit();
                let quiet = self.quiet;
                self.status
                    .get_or_insert_with(|| Status::new(quiet))
                    .say(m.to_string());
            }
            // A kind of report this display does not know yet.
            _ => {}
        }
    }

    fn finish_fit(&mut self) {
        if let Some((bar, _)) = &self.fit {
            bar.finish_and_clear();
        }
    }

    fn finish(&mut self) {
        self.finish_fit();
        if let Some(s) = &self.status {
            s.finish();
        }
    }
}

/// The encode summary on stderr: what was written, chosen, coded and decoded.
fn print_encoded(a: &Animation, strategy: &Strategy, e: &flatskin::Encoded, seconds: f64) {
    let (n, p, h, m) = (a.vertices(), a.frames(), e.handles, &e.measured);
    let bytes = m.bytes.len();
    let fit_seconds = e.fit.as_ref().map_or(String::new(), |f| {
        format!(" (fit {:.2} s)", f.seconds.iter().sum::<f64>())
    });
    let seconds = format!("{seconds:.2} s{fit_seconds}");
    if let Coded::Chosen(rate::Layout::Positions { .. }) = e.coded {
        eprintln!(
            "encoded {n} vertices x {p} frames as positions in {seconds}: {bytes} bytes, {:.3} bpfv",
            m.bpfv
        );
    } else {
        eprintln!(
            "encoded {n} vertices x {p} frames with {} in {seconds}: {bytes} bytes, {:.3} bpfv ({:.3} in HIS's convention)",
            plural(h, "handle"),
            m.bpfv,
            metrics::bpfv_his(h, n, p)
        );
    }
    if let Coded::Chosen(layout) = e.coded {
        let grid = match layout.step() {
            Some(0.0) => " as float32, bit for bit (lossless)".to_string(),
            Some(s) => format!(" on a grid of step {s:.4e}"),
            None => String::new(),
        };
        // Rate control reports its trials; a max-error encode its grid.
        let trials = match strategy.target() {
            Some(_) => format!(" after {}", plural(e.trials.len(), "trial")),
            None => String::new(),
        };
        eprintln!("chosen: {}{grid}{trials}", layout.name());
    }
    if let Some(q) = e.settings() {
        eprintln!("coding: {}", settings_text(&q, h));
    }
    if let Some(l) = e.loops {
        eprintln!(
            "E_RMS open loop {:.4}, closed loop {:.4} (kept the lower)",
            l.open_loop_erms, l.closed_loop_erms
        );
    }
    if let (Some(reason), Some(f)) = (e.precision, &e.fit) {
        eprintln!(
            "precision: the float rig decodes at E_RMS {:.4}; {} tried for E_RMS <= {:.4} ({}x) or below {}; kept {reason}",
            f.erms,
            plural(e.trials.len(), "precision"),
            rate::RIG_ERROR_BOUND * f.erms,
            rate::RIG_ERROR_BOUND,
            rate::FLOOR_ERMS
        );
    }
    let r = m.errors;
    eprintln!(
        "decoded: E_RMS {:.4} (centered {:.4}), KG {:.4} %, max {:.4} % of diagonal",
        r.erms, r.erms_centered, r.kg, r.max_err_pct_diag
    );
}

fn encode(
    input: &InputArgs,
    output: &Path,
    args: &FitArgs,
    coding: &CodingArgs,
    group: Option<usize>,
    as_json: bool,
    quiet: bool,
) -> Result<()> {
    let clock = std::time::Instant::now();
    let anonymous = memory::AnonymousPeak::start();
    let strategy = coding.strategy();
    let mut settings = args.settings(strategy);
    settings.candidates = coding.candidates.clone();
    let defaults = flatskin::EncodeOptions::default();
    settings.container = flatskin::EncodeOptions {
        frames_per_group: group.unwrap_or(defaults.frames_per_group),
        position_frames_per_group: group.unwrap_or(defaults.position_frames_per_group),
        position_coding: match coding.position_coding {
            LayerCoding::Range => PositionCoding::Range,
            LayerCoding::Segmented => PositionCoding::Segmented,
            LayerCoding::Segmented16 => PositionCoding::Segmented16,
        },
        ..defaults
    };
    // Refuse bad settings before any work (a fit may take minutes).
    settings
        .check()
        .map_err(|e| settings_in_flags(e, &strategy))?;
    input.check_output(output, Writes::Container)?;
    let loaded = input.load_with_notes(quiet || as_json)?;
    let mut display = EncodeDisplay {
        quiet: quiet || as_json,
        fit: None,
        status: None,
    };
    let result = pipeline::encode(&loaded, &settings, &mut |p| {
        display.show(p, || fit_progress(quiet || as_json, false))
    });
    display.finish();
    let encoded = result.map_err(|e| {
        let e = anyhow::Error::new(e);
        match &strategy {
            Strategy::MaxError { percent, .. } => {
                e.context(format!("{}: --max-error {percent}", input.name()))
            }
            s => match s.target() {
                Some(t) => e.context(format!("{}: rate control for {t}", input.name())),
                None => e,
            },
        }
    })?;
    formats::write_file(output, |w| {
        std::io::Write::write_all(w, &encoded.measured.bytes)
    })?;
    let seconds = clock.elapsed().as_secs_f64();
    let a = loaded.animation();
    if as_json {
        let mut summary = encoded.report(a, &strategy);
        for (k, v) in [
            ("seconds", json!(seconds)),
            ("peak_memory_mib", json!(peak_memory_mib())),
            ("peak_anonymous_mib", json!(anonymous.mib())),
        ] {
            summary.insert(k.into(), v);
        }
        println!("{}", serde_json::Value::Object(summary));
    } else if !quiet {
        print_encoded(a, &strategy, &encoded, seconds);
        match (peak_memory_mib(), anonymous.mib()) {
            (Some(mib), Some(anon)) if a.is_mapped() => eprintln!(
                "peak memory: {mib} MiB, about {anon} MiB of it not the mapped frames' pages (which \
                 the system drops when memory runs short)"
            ),
            (Some(mib), _) => eprintln!("peak memory: {mib} MiB"),
            _ => {}
        }
        eprintln!("wrote {}", output.display());
    }
    Ok(())
}

/// A half-open frame range `A..B` as Rust writes it (`A..` to the end, `..B` from 0).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct FrameRange {
    start: usize,
    end: Option<usize>,
}

fn parse_range(s: &str) -> std::result::Result<FrameRange, String> {
    let (a, b) = s
        .split_once("..")
        .ok_or_else(|| format!("{s:?} is not a range: write A..B (frames A to B-1), A.. or ..B"))?;
    let number = |t: &str| -> std::result::Result<Option<usize>, String> {
        if t.is_empty() {
            Ok(None)
        } else {
            t.parse()
                .map(Some)
                .map_err(|_| format!("{t:?} in {s:?} is not a frame number"))
        }
    };
    let (start, end) = (number(a)?.unwrap_or(0), number(b)?);
    match end {
        Some(e) if e < start => {
            return Err(format!(
                "{s:?} runs backwards: write the first frame first ({e}..{start}), the end \
                 exclusive"
            ));
        }
        Some(e) if e == start => {
            return Err(format!(
                "{s:?} is empty: the end is exclusive, so frame {start} alone is {start}..{}",
                start + 1
            ));
        }
        _ => {}
    }
    Ok(FrameRange { start, end })
}

/// Decodes frames `from..to` of an open decoder (frames before `from` are skipped without
/// skinning, for a reader that cannot seek), returning their positions and the error that
/// stopped decoding, if any.
/// Why [`decode_frames`] stopped early.
enum Stopped {
    /// The file: truncated or corrupt past this point.
    Decoding(flatskin::DecodeError),
    /// The output could not be written.
    Writing(formats::FormatError),
}

/// Decodes frames `from..to`, handing each to `write` as it comes out (no frame is kept).
fn decode_frames<R: std::io::Read>(
    decoder: &mut flatskin::Decoder<R>,
    from: usize,
    to: usize,
    mut write: impl FnMut(&[[f32; 3]]) -> Result<(), formats::FormatError>,
) -> Result<(), Stopped> {
    let n = decoder.header().vertices();
    let h = decoder.header().handles();
    let mut frame = vec![[0f32; 3]; n];
    let mut matrices = vec![[0f32; 12]; h];
    // Without a seek (standard input), skip to `from` without skinning.
    while decoder.next_frame_index() < from {
        match decoder.next_matrices(&mut matrices) {
            Ok(Some(_)) => {}
            Ok(None) => return Ok(()),
            Err(e) => return Err(Stopped::Decoding(e)),
        }
    }
    while decoder.next_frame_index() < to {
        match decoder.next_frame(&mut frame) {
            Ok(Some(_)) => write(&frame).map_err(Stopped::Writing)?,
            Ok(None) => break,
            Err(e) => return Err(Stopped::Decoding(e)),
        }
    }
    // Having handed out the last frame, read and check the rest of the file (indx, FEND,
    // nothing after it: `format-spec.md`, section 5); a range that stops earlier does not.
    if to == decoder.header().frames() {
        while decoder
            .next_matrices(&mut matrices)
            .map_err(Stopped::Decoding)?
            .is_some()
        {}
    }
    Ok(())
}

fn export(input: &Path, output: &Path, report_to: Report) -> Result<()> {
    output::check(output, Writes::Gltf, &[input.to_path_buf()])?;
    let packing = if output
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("gltf"))
    {
        flatskin::export::gltf::Packing::Gltf
    } else {
        flatskin::export::gltf::Packing::Glb
    };
    let name = input.display().to_string();
    let file = open_input(input)?;
    let (bytes, report) = flatskin::export::gltf::export(std::io::BufReader::new(file), packing)
        .with_context(|| name.clone())?;
    formats::write_file(output, |w| std::io::Write::write_all(w, &bytes))?;
    report_to.say(format_args!(
        "wrote {}: {} ({} joints: {} rigid or similarity, {} affine as two-node chains), {} influences per vertex, {} keys in {} ({}), {} bytes",
        output.display(),
        plural(report.handles, "handle"),
        report.joints,
        report.single_joints,
        report.chains,
        report.influence_slots,
        report.frames,
        plural(report.animations.len(), "animation"),
        report.animations.join(", "),
        bytes.len()
    ));
    report_to.json(
        json!({"input": name, "output": output.display().to_string(),
        "handles": report.handles, "joints": report.joints, "chains": report.chains,
        "influences": report.influence_slots, "keys": report.frames,
        "animations": report.animations, "bytes": bytes.len()}),
    );
    Ok(())
}

/// The frames and timing of the track named `name`, or `range` at the file's timing.
fn track_span<R: std::io::Read>(
    d: &flatskin::Decoder<R>,
    track: Option<&str>,
    range: FrameRange,
    file: &str,
) -> Result<(FrameRange, Option<flatskin::Timing>)> {
    let Some(name) = track else {
        return Ok((range, None));
    };
    let tracks = d.asset().tracks();
    let Some(t) = d.asset().track(name) else {
        let names: Vec<&str> = tracks.iter().map(|t| t.name()).collect();
        bail!(
            "{file}: no track {name:?}; {}",
            if names.is_empty() {
                "the file has no tracks (it is one animation)".to_string()
            } else {
                format!("the file has {}", names.join(", "))
            }
        );
    };
    let timing = flatskin::Timing::of_track(t);
    let range = FrameRange {
        start: t.first(),
        end: Some(t.first() + t.frames()),
    };
    Ok((range, Some(timing)))
}

fn decode(
    input: &Path,
    output: &Path,
    range: Option<FrameRange>,
    track: Option<&str>,
    format: Option<StreamFormat>,
    report: Report,
) -> Result<()> {
    let name = input.display().to_string();
    let stdin = input == Path::new("-");
    let inputs: Vec<PathBuf> = if stdin {
        Vec::new()
    } else {
        vec![input.to_path_buf()]
    };
    let stdout = output == Path::new("-");
    match (stdout, format) {
        (true, _) if report.json => bail!("--json prints on standard output: not with -o -"),
        (false, Some(_)) => bail!(
            "--format is for -o - (standard output); a file's name says its format (.pc2, .mdd)"
        ),
        (false, None) => output::check(output, Writes::Frames, &inputs)?,
        (true, _) => {}
    }
    let sink = Sink {
        output,
        stream: stdout.then(|| format.unwrap_or(StreamFormat::Pc2)),
        report,
    };
    // The encoder's own files can be large: no limit beyond the format's.
    let limits = flatskin::Limits::none();
    // The first track unless one is named (or a frame range asked for).
    let first_track = |asset: &flatskin::player::Asset| -> Option<String> {
        let free = !stdout && track.is_none() && range.is_none();
        free.then(|| first_of_several(report, &name, output, asset.tracks(), "track"))
            .flatten()
    };
    let range = range.unwrap_or(FrameRange {
        start: 0,
        end: None,
    });
    if stdin {
        let reader = std::io::BufReader::new(std::io::stdin().lock());
        let mut d =
            flatskin::Decoder::with_options(reader, limits.into()).with_context(|| name.clone())?;
        let first = first_track(d.asset());
        let (range, timing) = track_span(&d, track.or(first.as_deref()), range, &name)?;
        write_decoded(&mut d, Ok(()), range, timing, &name, &sink, &inputs)
    } else {
        let file = open_input(input)?;
        let reader = std::io::BufReader::new(file);
        let mut d =
            flatskin::Decoder::with_options(reader, limits.into()).with_context(|| name.clone())?;
        let first = first_track(d.asset());
        let (range, timing) = track_span(&d, track.or(first.as_deref()), range, &name)?;
        // A start past the end is refused by `write_decoded` before any frame is read.
        let from = range.start;
        let seeked = if from > 0 && from < d.header().frames() {
            d.seek(from)
        } else {
            Ok(())
        };
        write_decoded(&mut d, seeked, range, timing, &name, &sink, &inputs)
    }
}

/// Where `decode` writes: a file or sequence, or standard output in a stream format.
struct Sink<'a> {
    output: &'a Path,
    stream: Option<StreamFormat>,
    report: Report,
}

/// Decodes the frames `range` asks for from `d` (already sought to its start, with
/// `seeked` the outcome) and writes them to `output` as they come out, at `timing` (a
/// track's) or the header's: none is held beyond the one in hand. A decoding failure still
/// writes the complete frames before it.
fn write_decoded<R: std::io::Read>(
    d: &mut flatskin::Decoder<R>,
    seeked: Result<(), flatskin::DecodeError>,
    range: FrameRange,
    timing: Option<flatskin::Timing>,
    name: &str,
    sink: &Sink,
    inputs: &[PathBuf],
) -> Result<()> {
    let output = sink.output;
    let (header, triangles) = (d.header().clone(), d.triangles().map(<[_]>::to_vec));
    let (from, to) = frame_span(&header, range, name)?;
    let timing = timing.unwrap_or_else(|| {
        let mut timing: flatskin::Timing = header.timing().into();
        timing.start_frame = timing.frame_number(from) as f32;
        timing
    });
    let n = header.vertices();
    let mut writer = match sink.stream {
        Some(format) => formats::CacheWriter::to_stream(
            Box::new(std::io::BufWriter::new(std::io::stdout().lock())),
            Path::new("standard output"),
            format == StreamFormat::Mdd,
            n,
            to - from,
            &timing,
        )?,
        None => {
            output::refuse_inputs(&output::files_written(output, to - from, &timing)?, inputs)?;
            formats::CacheWriter::create_scene(
                output,
                n,
                to - from,
                &timing,
                triangles.as_deref().unwrap_or(&[]),
                d.asset(),
                if d.header().z_up() {
                    flatskin::UpAxis::Z
                } else {
                    flatskin::UpAxis::Y
                },
            )?
        }
    };
    let stopped = match seeked {
        Ok(()) => decode_frames(d, from, to, |frame| writer.write_frame(frame)).err(),
        Err(e) => Some(Stopped::Decoding(e)),
    };
    let frames = writer.written();
    if let Some(Stopped::Writing(e)) = stopped {
        return Err(anyhow::Error::new(e));
    }
    if frames > 0 {
        writer.finish()?;
        let shown = match sink.stream {
            Some(_) => "standard output".to_string(),
            None => output.display().to_string(),
        };
        sink.report.say(format_args!(
            "wrote {frames} frames ({from}..{}) of {n} vertices to {shown}",
            from + frames
        ));
        sink.report
            .json(json!({"input": name, "output": shown, "vertices": n,
            "first_frame": from, "frames": frames, "complete": stopped.is_none(),
            "peak_memory_mib": peak_memory_mib()}));
    }
    match stopped {
        Some(Stopped::Decoding(e)) if frames == to - from => {
            Err(anyhow::Error::new(e).context(format!(
                "{name}: every frame was written, but the file is damaged after its last frame"
            )))
        }
        Some(Stopped::Decoding(e)) => Err(anyhow::Error::new(e).context(format!(
            "{name}: decoding stopped after {frames} of {} frames{}",
            to - from,
            if frames > 0 {
                " (the complete frames were written)"
            } else {
                ""
            }
        ))),
        _ => Ok(()),
    }
}

/// The frames `range` asks for in a file of this header, refusing a range past the end.
fn frame_span(
    header: &flatskin::player::Header,
    range: FrameRange,
    name: &str,
) -> Result<(usize, usize)> {
    let p = header.frames();
    let to = range.end.unwrap_or(p);
    if range.start >= p || to > p {
        bail!(
            "{name}: --frames {}..{} asks for frames past the end (the file has frames 0..{p})",
            range.start,
            to
        );
    }
    Ok((range.start, to))
}

fn rd(
    inputs: &[PathBuf],
    output: &Path,
    handles: &[usize],
    influences: &[usize],
    options: &ReadArgs,
    quiet: bool,
    as_json: bool,
) -> Result<()> {
    use std::io::Write;
    output::check_folder(output)?;
    let mut svgs = Vec::new();
    let mut total = 0;
    std::fs::create_dir_all(output).map_err(|error| formats::FormatError::Io {
        path: output.to_path_buf(),
        error,
    })?;
    let csv_path = output.join("rd.csv");
    let mut csv =
        std::fs::File::create(&csv_path).with_context(|| format!("{}", csv_path.display()))?;
    writeln!(csv, "{}", flatskin_rd::CSV_HEADER)?;
    let sweep = flatskin_rd::Sweep {
        handles: handles.to_vec(),
        influences: influences.to_vec(),
        ..Default::default()
    };
    let clock = std::time::Instant::now();
    for (k, input) in inputs.iter().enumerate() {
        let clip = input
            .file_stem()
            .map_or_else(|| "clip".to_string(), |s| s.to_string_lossy().into_owned());
        let a = load(&Input::from_path(input, None), options, false)?.into_animation();
        let bar = Status::new(quiet);
        let mut points = Vec::new();
        let prefix = format!("[{}/{}] {clip}", k + 1, inputs.len());
        let mut progress = |m: &str| {
            bar.say(format!(
                "{prefix}: {m} ({:.0} s)",
                clock.elapsed().as_secs_f64()
            ))
        };
        let mut failure = None;
        let mut on_point = |p: flatskin_rd::Point| {
            if failure.is_none()
                && let Err(e) = writeln!(csv, "{}", p.csv()).and_then(|_| csv.flush())
            {
                failure = Some(e);
            }
            points.push(p);
        };
        flatskin_rd::sweep_clip(&clip, &a, &sweep, &mut progress, &mut on_point)
            .with_context(|| format!("{}", input.display()))?;
        if let Some(e) = failure {
            return Err(anyhow::Error::new(e).context(format!("{}", csv_path.display())));
        }
        bar.finish();
        let svg_path = output.join(format!("{clip}.svg"));
        std::fs::write(&svg_path, flatskin_rd::svg(&clip, &points))
            .with_context(|| format!("{}", svg_path.display()))?;
        if !quiet {
            eprintln!(
                "{prefix}: {} points, {:.0} s so far, wrote {}",
                points.len(),
                clock.elapsed().as_secs_f64(),
                svg_path.display()
            );
        }
        total += points.len();
        svgs.push(svg_path.display().to_string());
    }
    if as_json {
        println!(
            "{}",
            json!({"csv": csv_path.display().to_string(), "svgs": svgs, "points": total,
                "seconds": clock.elapsed().as_secs_f64()})
        );
    } else {
        eprintln!("wrote {}", csv_path.display());
    }
    Ok(())
}

fn run(cli: Cli) -> Result<()> {
    match &cli.command {
        Command::Info { input, json, quiet } => info(input, *json, *quiet),
        Command::Eval {
            reference,
            decoded,
            rest,
            bytes,
            file,
            read,
            json,
            quiet,
        } => eval(
            reference,
            decoded,
            rest.as_deref(),
            (*bytes, file.as_deref()),
            read,
            Report {
                json: *json,
                quiet: *quiet,
            },
        ),
        Command::Convert {
            input,
            output,
            json,
            quiet,
        } => convert(
            input,
            output,
            Report {
                json: *json,
                quiet: *quiet,
            },
        ),
        Command::Export {
            input,
            output,
            json,
            quiet,
        } => export(
            input,
            output,
            Report {
                json: *json,
                quiet: *quiet,
            },
        ),
        Command::Encode {
            input,
            output,
            fit: args,
            group,
            coding,
            json,
            quiet,
        } => encode(
            input,
            output,
            args,
            coding,
            group.map(|g| g as usize),
            *json,
            *quiet,
        ),
        Command::Decode {
            input,
            output,
            frames,
            track,
            format,
            json,
            quiet,
        } => decode(
            input,
            output,
            *frames,
            track.as_deref(),
            *format,
            Report {
                json: *json,
                quiet: *quiet,
            },
        ),
        Command::Rd {
            inputs,
            output,
            handles,
            influences,
            quiet,
            json,
            read,
        } => rd(
            inputs,
            output,
            handles,
            influences,
            read,
            *quiet || *json,
            *json,
        ),
        Command::Fit {
            input,
            output,
            fit: args,
            json,
            quiet,
            trace,
        } => fit(input, output, args, *json, *quiet, *trace),
    }
}

fn main() -> ExitCode {
    // Rust ignores SIGPIPE, so a write to a closed pipe is an error, and println! panics on it:
    // restore the default, which ends the program quietly as every Unix tool does.
    #[cfg(unix)]
    // SAFETY: called first, before any thread starts; SIG_DFL is a valid handler.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
    match run(Cli::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}{}", flags_for(&e));
            ExitCode::FAILURE
        }
    }
}

/// The flags that mend a library error, in the command line's words ("" for most errors).
fn flags_for(e: &anyhow::Error) -> &'static str {
    use flatskin::export::gltf::ExportError;
    use flatskin::fit::FitError;
    use flatskin::pipeline::PipelineError;
    for cause in e.chain() {
        let fit = cause
            .downcast_ref::<FitError>()
            .or_else(|| match cause.downcast_ref() {
                Some(PipelineError::Fit(f)) => Some(f),
                _ => None,
            });
        if let Some(FitError::NoFaces) = fit {
            return " (--rest MESH.obj)";
        }
        match cause.downcast_ref::<ExportError>() {
            Some(ExportError::PositionLayer) => return " (e.g. --handles 30 --influences 4)",
            Some(ExportError::TooManyInfluences { .. }) => return " (--influences 4)",
            _ => {}
        }
    }
    ""
}

/// The process's peak resident memory in MiB (Linux: `VmHWM` of /proc/self/status), or
/// `None` where the system does not say.
fn peak_memory_mib() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kib: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib.div_ceil(1024))
}

/// `count` and `noun`, the noun plural unless the count is 1: "1 handle", "3 handles".
fn plural(count: usize, noun: &str) -> String {
    if count == 1 {
        format!("1 {noun}")
    } else {
        format!("{count} {noun}s")
    }
}
