"""Static worlds: grids, the maze and warehouse generators, moving.ai IO, corridors, distances."""
