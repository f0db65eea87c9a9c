"""Handcrafted global descriptors the paper compares LocNet with (Sec. IV-B), plus Scan Context."""
