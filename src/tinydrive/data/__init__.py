"""The data box: published line-scan recordings and the sample store's files.

- :func:`load_dataset` / :func:`load_datasets`: read the published layout
  from a folder or a ``.tar.gz`` (cached by content hash); :func:`load_each` /
  :func:`load_combined` also say on the logger what ``skip_bad`` and
  ``allow_missing_states`` let through.
- :func:`write_dataset`: write the same layout back (PIL JPEG quality 75).
- :func:`tinydrive.data.audit.audit`: counts, duplicates, leakage and every bad file.
"""

from tinydrive.data.dataset import SPLITS, Dataset, Split, combine, frame_number, mix, name_metadata, row_hashes
from tinydrive.data.reader import LoadConfig, decode_line, load_combined, load_dataset, load_datasets, load_each, scan
from tinydrive.data.writer import JPEG_QUALITY, encode_line, write_dataset

__all__ = [
    "JPEG_QUALITY",
    "SPLITS",
    "Dataset",
    "LoadConfig",
    "Split",
    "combine",
    "decode_line",
    "encode_line",
    "frame_number",
    "load_combined",
    "load_dataset",
    "load_datasets",
    "load_each",
    "mix",
    "name_metadata",
    "row_hashes",
    "scan",
    "write_dataset",
]
