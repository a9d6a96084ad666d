//! The engine: a spec, a seed, and what the corruptions keep between frames.
//!
//! Most corruptions are pure functions of (image, spec, seed, episode, step, camera). Two kinds
//! of state make an owner necessary: scratch buffers (so a warm engine does not allocate per
//! frame) and frame freeze's held frame per camera. [`Engine`] owns both; the node keeps one for
//! its lifetime and the CLI one per directory, so frames of one sequence see each other.

use crate::corruptions::{salt, ApplyError, Context, Corruption, HeldFrame, Scratch};
use crate::frame::{GeometryError, Rgb8};
use crate::rng::DrawKey;
use crate::spec::Spec;

/// Most cameras whose held frames are kept. A peer can name any number of cameras; beyond this
/// the least recently seen one is forgotten (its next frame simply cannot be frozen).
pub const MAX_CAMERAS: usize = 16;

/// Why a frame was not corrupted.
#[derive(Debug, thiserror::Error)]
pub enum EngineError {
    #[error(transparent)]
    Geometry(#[from] GeometryError),
    #[error(transparent)]
    Apply(#[from] ApplyError),
}

/// Which frame of which run an image belongs to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct FrameId {
    pub episode: u64,
    pub step: u64,
}

#[derive(Debug)]
struct CameraState {
    name: String,
    /// One per spec item; only frame-freeze items use theirs.
    held: Vec<HeldFrame>,
}

/// Applies one spec with one seed, frame after frame.
#[derive(Debug)]
pub struct Engine {
    spec: Spec,
    seed: u64,
    salts: Vec<u64>,
    stateful: bool,
    /// Least recently used first.
    cameras: Vec<CameraState>,
    scratch: Scratch,
}

impl Engine {
    pub fn new(spec: Spec, seed: u64) -> Self {
        let mut engine = Self {
            spec: Spec::none(),
            seed,
            salts: Vec::new(),
            stateful: false,
            cameras: Vec::new(),
            scratch: Scratch::default(),
        };
        engine.set_spec(spec);
        engine
    }

    pub fn spec(&self) -> &Spec {
        &self.spec
    }

    pub fn seed(&self) -> u64 {
        self.seed
    }

    /// Switches spec. Held frames belong to the old spec's items and are forgotten.
    pub fn set_spec(&mut self, spec: Spec) {
        let mut seen: Vec<&'static str> = Vec::new();
        self.salts = spec
            .items()
            .iter()
            .map(|item| {
                let occurrence = seen.iter().filter(|&&name| name == item.name()).count();
                seen.push(item.name());
                salt(item, occurrence as u64)
            })
            .collect();
        self.stateful = spec.items().iter().any(|item| {
            matches!(
                item,
                Corruption::Extended(crate::corruptions::Extended::FrameFreeze, _)
            )
        });
        self.cameras.clear();
        self.spec = spec;
    }

    pub fn set_seed(&mut self, seed: u64) {
        self.seed = seed;
        self.cameras.clear();
    }

    /// Corrupts one camera's RGB8 image of frame `id` in place.
    ///
    /// On error the buffer may be partly corrupted: do not publish it as if it were whole.
    pub fn apply(
        &mut self,
        camera: &str,
        id: FrameId,
        width: usize,
        height: usize,
        data: &mut [u8],
    ) -> Result<(), EngineError> {
        let mut image = Rgb8::new(width, height, data)?;
        if self.spec.is_none() {
            return Ok(());
        }
        let key = DrawKey::new(self.seed, id.episode, id.step, camera);
        let items = self.spec.items().len();
        let mut unused = HeldFrame::default();
        let held: &mut [HeldFrame] = if self.stateful {
            &mut camera_state(&mut self.cameras, camera, items).held
        } else {
            std::slice::from_mut(&mut unused)
        };
        for (i, (item, &salt)) in self.spec.items().iter().zip(&self.salts).enumerate() {
            let slot = if self.stateful { i } else { 0 };
            item.apply(
                &mut image,
                Context {
                    key,
                    salt,
                    scratch: &mut self.scratch,
                    held: &mut held[slot],
                },
            )?;
        }
        Ok(())
    }
}

/// The state of `name`, created (evicting the least recently used) if new, moved to the
/// most-recently-used end.
fn camera_state<'a>(
    cameras: &'a mut Vec<CameraState>,
    name: &str,
    items: usize,
) -> &'a mut CameraState {
    let state = match cameras.iter().position(|c| c.name == name) {
        Some(at) => cameras.remove(at),
        None => {
            if cameras.len() >= MAX_CAMERAS {
                cameras.remove(0);
            }
            CameraState {
                name: name.to_owned(),
                held: vec![HeldFrame::default(); items],
            }
        }
    };
    cameras.push(state);
    let last = cameras.len() - 1;
    &mut cameras[last]
}
