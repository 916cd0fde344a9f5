//! fauna — learning 3D deformation of animals from 2D images.
//!
//! An implementation of Kanazawa, Kovalsky, Basri & Jacobs, "Learning 3D
//! Deformation of Animals from 2D Images" (Eurographics 2016). The modules
//! follow the paper:
//!
//! - [`mesh`]: the template surface **S** (§3): I/O, validation, geometry queries;
//! - [`mat3`]: 3×3 symmetric eigen and SVD by Jacobi rotations;
//! - [`tet`]: the auxiliary tetrahedral mesh **M** = (V, T), the linear MLS
//!   embedding x = Vα (§3.1) and the deformation gradients A_j(U) with the
//!   ARAP energy (eqn:ARAP);
//! - [`synth`]: a procedural quadruped with a hidden skeleton, posed ground
//!   truth and synthetic annotated views, for tests and the demo;
//! - [`annotations`]: the `annotations.json` click format;
//! - [`robust`]: M-estimation of residuals with outliers (scale, Tukey weights);
//! - [`camera`]: the weak-perspective camera (eqn:camera), robust to wrong clicks;
//! - [`prepare`]: template → normalised surface, tet mesh, embedding, report;
//! - [`solve`]: the convex problem for fixed cameras and rotations
//!   (eqn:opt_convex) and its solvers: sparse least squares (`unbounded`),
//!   fauna's ADMM (the default) and Clarabel's SDP (feature `sdp`);
//! - [`fit`]: Algorithm 1, the modes and schedules, and the fit's artefacts;
//! - [`preview`]: one image's quick `prior` fit on a coarse tet mesh, for
//!   the annotator's live preview;
//! - [`eval`]: the Table-1 metrics against vertex-aligned ground truth (§6);
//! - [`experiment`]: the synthetic-view protocol of §6 and Table 1;
//! - [`render`]: a small software rasteriser for pictures of fits;
//! - [`segment`]: normalised cuts of the learned stiffness into parts (§6);
//! - [`service`] (feature `service`): `fauna serve`, the HTTP API and job
//!   queue around [`fit`].
//!
//! Apart from [`service`], which only calls into them, nothing here knows
//! about HTTP or SQL.

pub mod annotations;
pub mod camera;
pub mod eval;
pub mod experiment;
pub mod fit;
pub mod fsutil;
pub mod mat3;
pub mod mesh;
pub mod prepare;
pub mod preview;
pub mod render;
pub mod robust;
pub mod segment;
#[cfg(feature = "service")]
pub mod service;
pub mod solve;
pub mod spatial;
pub mod synth;
pub mod tet;
mod whole;
