"""The only code that knows file formats (FORMAT.md): views, pairs, sequences, datasets,
RGB-D recordings, point clouds and pose reports."""
