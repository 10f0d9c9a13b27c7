"""The LCM backend of the hardware seam: an adapter onto a real arm's bus."""
