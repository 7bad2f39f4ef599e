//! The crate's one error type; the Python layer maps each variant to `ValueError` or
//! `TypeError`.

/// Why a kernel refused its input. Kernels never panic on user input: they return one of these.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum Error {
    /// An image with a zero-length axis has no pixels to filter.
    #[error("image must have at least one row and one column, got shape ({rows}, {cols})")]
    EmptyImage { rows: usize, cols: usize },
    /// Pixel indices are 32-bit; a padded image beyond that cannot be addressed.
    #[error("image of shape ({rows}, {cols}) is too large: at most {max} pixels including a 1-pixel border")]
    ImageTooLarge { rows: usize, cols: usize, max: u64 },
    /// A parameter outside the range or choices the contract allows.
    #[error("{name} must be {allowed}, got {value}")]
    InvalidParameter {
        name: &'static str,
        value: String,
        allowed: String,
    },
    /// A parameter name the contract does not have.
    #[error("unknown filter parameter {name}; the parameters are {known}")]
    UnknownParameter { name: String, known: String },
    /// A companion image (a mask beside a skeleton) of another shape.
    #[error("{name} must have the skeleton's shape {expected:?}, got {got:?}")]
    ShapeMismatch {
        name: &'static str,
        expected: (usize, usize),
        got: (usize, usize),
    },
    /// Per-pixel values (one per skeleton pixel) of another length.
    #[error("{name} must have one entry per skeleton pixel ({expected}), got {got}")]
    LengthMismatch {
        name: &'static str,
        expected: usize,
        got: usize,
    },
}

pub type Result<T> = std::result::Result<T, Error>;
