pub mod arrays;
pub mod carmen;
