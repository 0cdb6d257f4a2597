"""The files engineers and clients exchange: taught poses, roughness tables and height maps as
CSV (millimetres and radians, micrometres), read into checked arrays with row-numbered errors."""
