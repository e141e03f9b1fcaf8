pub mod carmen;
