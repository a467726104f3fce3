"""Small shared helpers: pose transforms, box geometry, atomic file writes."""
