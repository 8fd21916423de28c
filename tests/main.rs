//! The end-to-end suite: one test binary (one link) for every file here, each a module. It is
//! the CLI crate's test (`cli/Cargo.toml`), so the `flatskin` binary it runs is built first.

mod common;

mod asset;
mod cli;
mod container;
mod fit;
mod formats;
mod gltf;
mod mapped;
mod player;
mod positions;
mod quantised;
mod rate;
mod readers;
mod shared;
mod skinning;
