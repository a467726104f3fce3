"""Small shared helpers (layer 0): pose transforms, atomic file writes, size-limited YAML reading and plain
YAML writing, writable-folder checks, a host-synchronisation counter."""
