//! crt-node: restores camera frames on the bus with an ONNX-exported CRT generator.
//!
//! `robot/cam/corrupted` → [`node`] (latest-only subscriber) → [`restorer`] (gate each image with
//! the [`detector`], batch the frame's cameras, [`pixels`] conversions, [`model`] inference
//! through ONNX Runtime: [`onnx`], located by [`runtime`]) → `robot/cam/restored`, with the hop
//! and the restoration record stamped, and [`health`] answering on `robot/health/<node>`.

pub mod cli;
pub mod detector;
pub mod health;
pub mod model;
pub mod node;
pub mod onnx;
pub mod pixels;
pub mod restorer;
pub mod runtime;
