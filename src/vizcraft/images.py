"""Reading photos: one reader for every tool, so a damaged file is refused the same way.

OpenCV decodes a truncated JPEG without an error, its missing rows grey; Pillow's full
decode is what tells. A photo is read by OpenCV (every format the tools take) and checked by
Pillow where Pillow knows the format.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
from PIL import Image, UnidentifiedImageError


def read_rgb(path, what: str = "image") -> np.ndarray:
    """(H, W, 3) uint8 RGB of an image file.

    Raises ValueError naming the file (and ``what`` it is: "photo", "background image") when
    it cannot be read or is damaged or cut short.

    Examples
    --------
    >>> import tempfile
    >>> folder = Path(tempfile.mkdtemp())
    >>> _ = cv2.imwrite(str(folder / "red.png"), np.full((2, 3, 3), (0, 0, 255), np.uint8))
    >>> read_rgb(folder / "red.png")[0, 0].tolist()
    [255, 0, 0]
    """
    path = Path(path)
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        reason = "no such file" if not path.exists() else f"cannot read the {what} (not an image file?)"
        raise ValueError(f"{path}: {reason}")
    try:
        with Image.open(path) as whole:
            whole.load()
    except UnidentifiedImageError:
        pass                                   # a format only OpenCV reads: trusted as read
    except OSError as e:
        raise ValueError(f"{path}: the {what} file is damaged or cut short ({e})") from None
    return np.ascontiguousarray(img[..., ::-1])
