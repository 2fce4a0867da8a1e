"""Turning submitted form fields into a SubmissionMeta, with errors keyed by field name."""

from __future__ import annotations

from collections.abc import Mapping

from lidarbench.server.schemas import SubmissionMeta
from lidarbench.server.submitting import FieldErrors
from pydantic import ValidationError
from starlette.datastructures import UploadFile

META_FIELDS = tuple(SubmissionMeta.model_fields)


def meta_from_fields(values: Mapping[str, object]) -> SubmissionMeta:
    """Empty strings mean "not given" (HTML forms send every field)."""
    data = {k: v for k, v in values.items() if k in META_FIELDS and v not in ("", None)}
    try:
        return SubmissionMeta.model_validate(data)
    except ValidationError as e:
        errors = {}
        for err in e.errors():
            name = str(err["loc"][0]) if err.get("loc") else "form"
            msg = str(err.get("msg", "invalid")).removeprefix("Value error, ")
            errors[name] = "required" if err.get("type") == "missing" else msg
        raise FieldErrors(errors) from None


async def read_limited(upload: UploadFile | None, max_bytes: int) -> tuple[str, bytes]:
    """The file's name and bytes, or FieldErrors / HTTP 413 when missing or too large."""
    from lidarbench.server.limits import TooLarge

    if upload is None or not isinstance(upload, UploadFile) or not upload.filename:
        raise FieldErrors({"file": "choose a trajectory file to upload (TUM, TIERS CSV, KITTI or EuRoC)"})
    data = await upload.read(max_bytes + 1)
    if len(data) > max_bytes:
        raise TooLarge(max_bytes)
    return upload.filename, data
