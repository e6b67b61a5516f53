"""Evaluation of costmaps and planners against demonstrations."""
