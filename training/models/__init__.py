"""The torch models, one architecture per file (STYLE.md: the diffusers single-file policy)."""
