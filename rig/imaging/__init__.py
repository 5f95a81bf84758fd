"""Raw image formats: DNG in and out, demosaicing with rawpy, 16-bit TIFF."""
