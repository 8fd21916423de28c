//! What the encoder reports on its way: notes for the user, the fit's stages and the steps of a
//! search, in one type that [`crate::pipeline::encode`] and [`crate::rate`]'s searches hand to
//! their `progress` callback.

use crate::fit;

/// What the encoder reports on its way ([`crate::pipeline::encode`], rate control), for a
/// progress display.
#[derive(Clone, Copy, Debug)]
#[non_exhaustive]
pub enum Progress<'a> {
    /// A default taken or a limit met, worth telling the user (not an error).
    Note(&'a Note),
    /// The fit's stage and iteration.
    Fit(&'a fit::Progress),
    /// A step of a search: a precision, grid step or handle count being tried.
    Step(&'a str),
}

/// Something the encoder decided that the user did not ask for.
#[derive(Clone, Debug, PartialEq)]
#[non_exhaustive]
pub enum Note {
    /// An animated asset took defaults that glTF export can write: a handle per joint of its
    /// skin (`handles`) and at most `influences` weights per vertex (each `None` when given).
    AssetDefaults {
        /// The handles taken (the skin's joints).
        handles: Option<usize>,
        /// The influences taken.
        influences: Option<usize>,
    },
    /// More influences asked than there are handles: a vertex has at most h.
    InfluencesAboveHandles {
        /// K asked.
        influences: usize,
        /// h.
        handles: usize,
    },
    /// The fit made fewer handles than asked: the clip's motion supports no more.
    FewerHandles {
        /// Handles asked for.
        asked: usize,
        /// Handles fitted.
        fitted: usize,
    },
}

impl Note {
    /// The defaults a [`Note::AssetDefaults`] took, in words ("24 handles (its joints) and at
    /// most 4 influences"); empty for any other note.
    pub fn defaults_taken(&self) -> String {
        let Note::AssetDefaults {
            handles,
            influences,
        } = self
        else {
            return String::new();
        };
        let said: Vec<String> = [
            handles.map(|h| format!("{h} handles (its joints)")),
            influences.map(|k| format!("at most {k} influences")),
        ]
        .into_iter()
        .flatten()
        .collect();
        said.join(" and ")
    }
}

impl std::fmt::Display for Note {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Note::AssetDefaults { .. } => write!(
                f,
                "an animated asset: {}, so that glTF export can write it",
                self.defaults_taken()
            ),
            Note::InfluencesAboveHandles {
                influences,
                handles,
            } => write!(
                f,
                "{influences} influences with {handles} handles: a vertex has at most {handles}"
            ),
            Note::FewerHandles { asked, fitted } => write!(
                f,
                "{asked} handles asked, {fitted} fitted: the clip's motion supports no more (its \
                 one-ring motions span a flat of {} dimensions, or every frame is the same)",
                fitted.saturating_sub(1)
            ),
        }
    }
}
