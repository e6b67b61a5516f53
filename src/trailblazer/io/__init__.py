"""File input and output: the only package of Trailblazer that opens files."""
