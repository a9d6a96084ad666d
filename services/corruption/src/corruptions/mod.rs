//! The corruptions, one module each, and the types that name them.
//!
//! Two families, written and read in one grammar by [`crate::spec`] (which depends on this
//! module, never the reverse):
//!
//! - [`Paper`]: the five of the CRT paper (section IV-A), each with one continuous parameter
//!   whose default is the paper's setting;
//! - [`Extended`]: what a robotics engineer would also test against, each at a [`Severity`]
//!   from 1 (mild) to 5 (severe), with the per-severity values in the module's `SEVERITY` table.
//!
//! Every module exposes `apply(image, …)` working in place on the RGB8 buffer, a `describe()`
//! line for `crt-corrupt --list` built from the same constants the code uses (so the
//! documentation cannot drift from the behaviour), its defaults and ranges as constants, and
//! `DRAWS`: whether what it models is drawn once per episode, at every step, or never
//! ([`Draws`]). The dispatch below gives each the stream its `DRAWS` names.

use std::fmt;

use crate::frame::Rgb8;
use crate::rng::{hash_name, DrawKey, Draws};

mod blob;
mod tone;

pub mod brightness;
pub mod centered_square;
pub mod contrast;
pub mod cracked_lens;
pub mod dead_pixels;
pub mod defocus_blur;
pub mod exposure;
pub mod frame_freeze;
pub mod gaussian_noise;
pub mod horizontal_lines;
pub mod jpeg;
pub mod lens_dirt;
pub mod motion_blur;
pub mod salt_and_pepper;
pub mod scanline_dropout;
pub mod vertical_lines;
pub mod water_drops;

pub use frame_freeze::HeldFrame;

/// One corruption with its parameter.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Corruption {
    Paper(Paper),
    Extended(Extended, Severity),
}

/// The paper's five corruptions (four names: the 20 % and 50 % lines are one parameter apart).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Paper {
    /// Black square at the centre; `side` is a fraction of min(H, W).
    CenteredSquare { side: f64 },
    /// Zero-mean Gaussian noise of standard deviation `std` on the [0, 1] scale.
    GaussianNoise { std: f64 },
    /// Black rows covering exactly `fraction` of the rows.
    HorizontalLines { fraction: f64 },
    /// `count` semi-transparent, blurred circular drops.
    WaterDrops { count: u32 },
}

impl Paper {
    /// Each at its default, in the order `--list` prints them.
    pub const ALL: [Paper; 4] = [
        Paper::CenteredSquare {
            side: centered_square::DEFAULT_SIDE,
        },
        Paper::GaussianNoise {
            std: gaussian_noise::DEFAULT_STD,
        },
        Paper::HorizontalLines {
            fraction: horizontal_lines::DEFAULT_FRACTION,
        },
        Paper::WaterDrops {
            count: water_drops::DEFAULT_COUNT,
        },
    ];

    pub fn name(&self) -> &'static str {
        match self {
            Self::CenteredSquare { .. } => "centered-square",
            Self::GaussianNoise { .. } => "gaussian-noise",
            Self::HorizontalLines { .. } => "horizontal-lines",
            Self::WaterDrops { .. } => "water-drops",
        }
    }

    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|paper| paper.name() == name)
    }

    /// Whether it is drawn per episode, per step or never: its module's `DRAWS`.
    pub fn draws(&self) -> Draws {
        match self {
            Self::CenteredSquare { .. } => centered_square::DRAWS,
            Self::GaussianNoise { .. } => gaussian_noise::DRAWS,
            Self::HorizontalLines { .. } => horizontal_lines::DRAWS,
            Self::WaterDrops { .. } => water_drops::DRAWS,
        }
    }

    /// The `--list` line: what it does and every default it uses.
    pub fn describe(&self) -> String {
        match self {
            Self::CenteredSquare { .. } => centered_square::describe(),
            Self::GaussianNoise { .. } => gaussian_noise::describe(),
            Self::HorizontalLines { .. } => horizontal_lines::describe(),
            Self::WaterDrops { .. } => water_drops::describe(),
        }
    }
}

/// The extended set, each taking a severity.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Extended {
    DeadPixels,
    SaltAndPepper,
    MotionBlur,
    DefocusBlur,
    Jpeg,
    Brightness,
    Contrast,
    Exposure,
    VerticalLines,
    ScanlineDropout,
    LensDirt,
    CrackedLens,
    FrameFreeze,
}

impl Extended {
    pub const ALL: [Extended; 13] = [
        Self::DeadPixels,
        Self::SaltAndPepper,
        Self::MotionBlur,
        Self::DefocusBlur,
        Self::Jpeg,
        Self::Brightness,
        Self::Contrast,
        Self::Exposure,
        Self::VerticalLines,
        Self::ScanlineDropout,
        Self::LensDirt,
        Self::CrackedLens,
        Self::FrameFreeze,
    ];

    pub fn name(&self) -> &'static str {
        match self {
            Self::DeadPixels => "dead-pixels",
            Self::SaltAndPepper => "salt-and-pepper",
            Self::MotionBlur => "motion-blur",
            Self::DefocusBlur => "defocus-blur",
            Self::Jpeg => "jpeg",
            Self::Brightness => "brightness",
            Self::Contrast => "contrast",
            Self::Exposure => "exposure",
            Self::VerticalLines => "vertical-lines",
            Self::ScanlineDropout => "scanline-dropout",
            Self::LensDirt => "lens-dirt",
            Self::CrackedLens => "cracked-lens",
            Self::FrameFreeze => "frame-freeze",
        }
    }

    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL
            .into_iter()
            .find(|extended| extended.name() == name)
    }

    /// Whether it is drawn per episode, per step or never: its module's `DRAWS`.
    pub fn draws(&self) -> Draws {
        match self {
            Self::DeadPixels => dead_pixels::DRAWS,
            Self::SaltAndPepper => salt_and_pepper::DRAWS,
            Self::MotionBlur => motion_blur::DRAWS,
            Self::DefocusBlur => defocus_blur::DRAWS,
            Self::Jpeg => jpeg::DRAWS,
            Self::Brightness => brightness::DRAWS,
            Self::Contrast => contrast::DRAWS,
            Self::Exposure => exposure::DRAWS,
            Self::VerticalLines => vertical_lines::DRAWS,
            Self::ScanlineDropout => scanline_dropout::DRAWS,
            Self::LensDirt => lens_dirt::DRAWS,
            Self::CrackedLens => cracked_lens::DRAWS,
            Self::FrameFreeze => frame_freeze::DRAWS,
        }
    }

    /// The `--list` line: what it does and every default it uses.
    pub fn describe(&self) -> String {
        match self {
            Self::DeadPixels => dead_pixels::describe(),
            Self::SaltAndPepper => salt_and_pepper::describe(),
            Self::MotionBlur => motion_blur::describe(),
            Self::DefocusBlur => defocus_blur::describe(),
            Self::Jpeg => jpeg::describe(),
            Self::Brightness => brightness::describe(),
            Self::Contrast => contrast::describe(),
            Self::Exposure => exposure::describe(),
            Self::VerticalLines => vertical_lines::describe(),
            Self::ScanlineDropout => scanline_dropout::describe(),
            Self::LensDirt => lens_dirt::describe(),
            Self::CrackedLens => cracked_lens::describe(),
            Self::FrameFreeze => frame_freeze::describe(),
        }
    }
}

/// 1 (mild) ..= 5 (severe).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub struct Severity(u8);

impl Severity {
    pub fn new(level: u8) -> Option<Self> {
        (1..=5).contains(&level).then_some(Self(level))
    }

    pub fn level(&self) -> u8 {
        self.0
    }

    /// This severity's entry of a five-entry table.
    pub fn pick<T: Copy>(&self, table: &[T; 5]) -> T {
        table[usize::from(self.0 - 1)]
    }
}

/// The values a paper parameter may take: from `low` (included or not) up to `high`
/// (included). A corruption declares its range; the spec grammar checks parsed text against
/// it, and `describe()` prints it (`(0, 1]`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Interval {
    pub low: f64,
    pub low_included: bool,
    pub high: f64,
}

impl Interval {
    /// `(low, high]`.
    pub const fn left_open(low: f64, high: f64) -> Self {
        Self {
            low,
            low_included: false,
            high,
        }
    }

    /// `[low, high]`.
    pub const fn closed(low: f64, high: f64) -> Self {
        Self {
            low,
            low_included: true,
            high,
        }
    }
}

impl fmt::Display for Interval {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let open = if self.low_included { '[' } else { '(' };
        write!(f, "{open}{}, {}]", self.low, self.high)
    }
}

/// Formats a severity table for `--list`: `1: a, 2: b, …`.
pub(crate) fn table<T: fmt::Display>(table: &[T; 5]) -> String {
    table
        .iter()
        .enumerate()
        .map(|(i, value)| format!("@{}: {value}", i + 1))
        .collect::<Vec<_>>()
        .join(", ")
}

/// Buffers reused from frame to frame, so a warm engine allocates nothing per frame for most
/// corruptions (JPEG's codec buffers are the exception).
#[derive(Debug, Default)]
pub struct Scratch {
    pub bytes: Vec<u8>,
    pub indices: Vec<usize>,
    pub sums: Vec<u32>,
    pub floats: Vec<f32>,
    /// Motion blur's merged kernel.
    pub taps: Vec<motion_blur::Tap>,
    /// Gaussian noise's offsets for the current standard deviation.
    pub noise: gaussian_noise::Offsets,
}

/// What one corruption needs besides the image.
pub struct Context<'a> {
    pub key: DrawKey,
    /// Separates this item's draws from every other item's (see [`salt`]).
    pub salt: u64,
    pub scratch: &'a mut Scratch,
    /// This item's memory of the previous frame on this camera (frame freeze only).
    pub held: &'a mut HeldFrame,
}

/// Why a corruption could not be applied. The image may be partly modified; callers drop it.
#[derive(Debug, thiserror::Error)]
pub enum ApplyError {
    #[error("JPEG round trip failed: {0}")]
    Jpeg(String),
}

/// The salt of the `occurrence`-th item of this name in a spec: depends on the name, not on
/// the position, so adding noise to a spec does not move its water drops.
pub fn salt(corruption: &Corruption, occurrence: u64) -> u64 {
    let name = match corruption {
        Corruption::Paper(paper) => paper.name(),
        Corruption::Extended(extended, _) => extended.name(),
    };
    hash_name(name) ^ occurrence.wrapping_mul(0x9e37_79b9_7f4a_7c15)
}

impl Corruption {
    pub fn name(&self) -> &'static str {
        match self {
            Self::Paper(paper) => paper.name(),
            Self::Extended(extended, _) => extended.name(),
        }
    }

    /// Whether it is drawn per episode, per step or never: its module's `DRAWS`.
    pub fn draws(&self) -> Draws {
        match self {
            Self::Paper(paper) => paper.draws(),
            Self::Extended(extended, _) => extended.draws(),
        }
    }

    /// Applies this corruption to `image` in place, with the stream its `DRAWS` names.
    pub fn apply(&self, image: &mut Rgb8<'_>, cx: Context<'_>) -> Result<(), ApplyError> {
        let Context {
            key,
            salt,
            scratch,
            held,
        } = cx;
        let stream = key.stream(self.draws(), salt);
        match *self {
            Self::Paper(Paper::CenteredSquare { side }) => centered_square::apply(image, side),
            Self::Paper(Paper::GaussianNoise { std }) => {
                gaussian_noise::apply(image, std, stream, scratch)
            }
            Self::Paper(Paper::HorizontalLines { fraction }) => {
                horizontal_lines::apply(image, fraction, stream, scratch)
            }
            Self::Paper(Paper::WaterDrops { count }) => {
                water_drops::apply(image, count, stream, scratch)
            }
            Self::Extended(extended, severity) => match extended {
                Extended::DeadPixels => dead_pixels::apply(image, severity, stream),
                Extended::SaltAndPepper => salt_and_pepper::apply(image, severity, stream),
                Extended::MotionBlur => motion_blur::apply(image, severity, stream, scratch),
                Extended::DefocusBlur => defocus_blur::apply(image, severity, scratch),
                Extended::Jpeg => return jpeg::apply(image, severity),
                Extended::Brightness => brightness::apply(image, severity),
                Extended::Contrast => contrast::apply(image, severity),
                Extended::Exposure => exposure::apply(image, severity),
                Extended::VerticalLines => vertical_lines::apply(image, severity, stream, scratch),
                Extended::ScanlineDropout => {
                    scanline_dropout::apply(image, severity, stream, scratch)
                }
                Extended::LensDirt => lens_dirt::apply(image, severity, stream, scratch),
                Extended::CrackedLens => cracked_lens::apply(image, severity, stream),
                Extended::FrameFreeze => {
                    frame_freeze::apply(image, severity, &key, stream, held);
                }
            },
        }
        Ok(())
    }
}
