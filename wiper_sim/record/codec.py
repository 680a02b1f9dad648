"""How values and images are stored in a run log's messages.

- JSON: `to_json` makes any logged value JSON-ready (numpy arrays become lists, enums their value, dataclasses
  dicts, non-finite floats {"$float": "nan" | "inf" | "-inf"}, so that the files stay standard JSON);
  `from_json` restores the tagged floats.
- Images: `encode_image` gives PNG (lossless, uint8 or uint16) or JPEG (lossy, uint8) bytes of an RGB, RGBA or
  grey image; `decode_image` gives it back, checking the shape and dtype the log recorded.
"""

from __future__ import annotations

import dataclasses
import enum
import math
from pathlib import Path
from typing import Any

import cv2
import numpy as np

# --------------------------------------------------------------------------------------------------------------
# JSON


def to_json(value: Any, where: str = "value") -> Any:
    """A JSON-ready copy of `value`: numpy arrays become lists, enums their value, dataclasses dicts, tuples
    lists, non-finite floats {"$float": "nan"|"inf"|"-inf"}. Raises TypeError naming the offending key."""
    if isinstance(value, float) or isinstance(value, np.floating):
        value = float(value)
        if math.isfinite(value):
            return value
        return {"$float": "nan" if math.isnan(value) else ("inf" if value > 0 else "-inf")}
    if value is None or isinstance(value, (bool, int, str)):
        return value
    if isinstance(value, enum.Enum):
        return to_json(value.value, where)
    if isinstance(value, (np.bool_, np.integer)):
        return value.item()
    if isinstance(value, np.ndarray):
        return to_json(value.tolist(), where)
    if isinstance(value, Path):
        return str(value)
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return to_json(dataclasses.asdict(value), where)
    if isinstance(value, dict):
        return {str(k): to_json(v, f"{where}.{k}") for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [to_json(v, f"{where}[{i}]") for i, v in enumerate(value)]
    raise TypeError(f"{where}: a {type(value).__name__} cannot be logged as JSON")


_FLOAT_TAGS = {"nan": math.nan, "inf": math.inf, "-inf": -math.inf}


def from_json(value: Any) -> Any:
    """The inverse of `to_json` for what JSON can hold: restores the {"$float": ...} tags."""
    if isinstance(value, dict):
        if len(value) == 1 and "$float" in value and value["$float"] in _FLOAT_TAGS:
            return _FLOAT_TAGS[value["$float"]]
        return {k: from_json(v) for k, v in value.items()}
    if isinstance(value, list):
        return [from_json(v) for v in value]
    return value


# --------------------------------------------------------------------------------------------------------------
# Images


def encode_image(image: np.ndarray, image_format: str = "png", jpeg_quality: int = 95,
                 png_level: int = 1) -> bytes:
    """PNG (lossless, uint8 or uint16) or JPEG (lossy, uint8) bytes of an RGB, RGBA or grey image."""
    image = np.ascontiguousarray(image)
    if image.ndim == 3 and image.shape[2] == 3:
        image = cv2.cvtColor(image, cv2.COLOR_RGB2BGR)
    elif image.ndim == 3 and image.shape[2] == 4:
        image = cv2.cvtColor(image, cv2.COLOR_RGBA2BGRA)
    elif not (image.ndim == 2 or (image.ndim == 3 and image.shape[2] == 1)):
        raise ValueError(f"cannot log an image of shape {image.shape}: expected HxW, HxWx1, HxWx3 or HxWx4")
    if image_format == "png":
        if image.dtype not in (np.uint8, np.uint16):
            raise ValueError(f"PNG holds uint8 or uint16 images, not {image.dtype}")
        ok, buf = cv2.imencode(".png", image, [cv2.IMWRITE_PNG_COMPRESSION, int(png_level)])
    elif image_format == "jpeg":
        if image.dtype != np.uint8 or (image.ndim == 3 and image.shape[2] == 4):
            raise ValueError(f"JPEG holds uint8 grey or RGB images, not {image.dtype} {image.shape}")
        ok, buf = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)])
    else:
        raise ValueError(f"image_format must be 'png' or 'jpeg', not {image_format!r}")
    if not ok:
        raise ValueError(f"OpenCV could not encode a {image.dtype} {image.shape} image as {image_format}")
    return buf.tobytes()


def decode_image(data: bytes, shape: tuple[int, ...] | None = None, dtype: str | None = None) -> np.ndarray:
    """The RGB(A) or grey image in PNG/JPEG `data`; checks `shape` and `dtype` where given (ValueError)."""
    image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise ValueError(f"{len(data)} bytes of image data that OpenCV cannot decode")
    if image.ndim == 3 and image.shape[2] == 3:
        image = cv2.cvtColor(image, cv2.COLOR_BGR2RGB)
    elif image.ndim == 3 and image.shape[2] == 4:
        image = cv2.cvtColor(image, cv2.COLOR_BGRA2RGBA)
    if shape is not None:
        if image.ndim == 2 and len(shape) == 3 and shape[2] == 1:
            image = image[:, :, None]
        if tuple(image.shape) != tuple(shape):
            raise ValueError(f"decoded image has shape {image.shape}, the log says {tuple(shape)}")
    if dtype is not None and str(image.dtype) != dtype:
        raise ValueError(f"decoded image has dtype {image.dtype}, the log says {dtype}")
    return image

