"""Pure numpy models of the paper: channel, receiving aperture, augmented plant, photodetector."""
