"""tinydrive: tiny CNNs that drive a line-scan mini-vehicle robustly.

Boxes of the data flow, one sub-package each (upstream first):
``data`` (published recordings, sample store I/O), ``nets`` (the VNN family
and LeNet5), ``train`` (training and evaluation). The CLI (``tinydrive``)
only parses arguments and calls them.
"""

from importlib.metadata import PackageNotFoundError, version

from tinydrive.states import LINE_WIDTH, NUM_STATES, STATES

try:
    __version__ = version("tinydrive")
except PackageNotFoundError:  # running from a source tree without install
    __version__ = "0.0.0+unknown"

__all__ = ["LINE_WIDTH", "NUM_STATES", "STATES", "__version__"]
