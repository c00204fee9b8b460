//! Camera geometry: the paper's camera matrix, its partitioned inverse and the point interaction
//! matrix.

pub mod camera;

pub use camera::{back_project, camera_matrix, interaction_matrix, project, GeometryError};
