//! servod without a bus: the CSV replay of DESIGN.md ([`replay`]) and the stability
//! bounds of the paper's Section V ([`analysis`]).

pub mod analysis;
pub mod replay;
