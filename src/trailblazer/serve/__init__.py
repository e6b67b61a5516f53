"""`trailblazer serve`: plan and replan on the map in a browser."""
