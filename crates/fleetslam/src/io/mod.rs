pub mod arrays;
pub mod carmen;
pub mod lines;
