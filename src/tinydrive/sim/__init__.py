"""The track world: circuits, a line-scan camera, vehicles, and datasets drawn from them."""
