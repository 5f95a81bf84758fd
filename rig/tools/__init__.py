"""Small commands about the rig's own files."""
