"""3D vessel motion from a single fluoroscopy frame."""
