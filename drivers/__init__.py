"""Hardware behind small interfaces, each with a real and a simulated implementation.

``frame_files`` reads recorded frames (organized PCD files and frame folders).
"""
