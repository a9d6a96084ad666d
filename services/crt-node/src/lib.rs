//! crt-node: restores camera frames on the bus with an ONNX-exported CRT generator.
//!
//! `robot/cam/corrupted` → [`node`] (latest-only subscriber) → [`restorer`] (batch the frame's
//! cameras, [`pixels`] conversions, [`model`] inference through ONNX Runtime located by
//! [`runtime`]) → `robot/cam/restored`, with the hop and the restoration record stamped, and
//! [`health`] answering queries on `robot/health/<node>`.

pub mod cli;
pub mod health;
pub mod model;
pub mod node;
pub mod pixels;
pub mod restorer;
pub mod runtime;
