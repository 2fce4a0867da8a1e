"""Turning submitted form fields into a SubmissionMeta, with errors keyed by field name."""

from __future__ import annotations

from collections.abc import Mapping

from lidarbench.server.schemas import SubmissionMeta, SubmissionPatch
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
        raise field_errors(e) from None


def patch_from_fields(values: Mapping[str, object]) -> SubmissionPatch:
    """The API's SubmissionPatch from a page form; a blank method name is an error, not "unchanged"."""
    if "method" in values and not str(values["method"] or "").strip():
        raise FieldErrors({"method": "a submission needs a method name (1-80 characters)"})
    try:
        return SubmissionPatch.model_validate({k: v for k, v in values.items() if v not in ("", None)})
    except ValidationError as e:
        raise field_errors(e) from None


def field_errors(error: ValidationError) -> FieldErrors:
    errors = {}
    for err in error.errors():
        name = str(err["loc"][0]) if err.get("loc") else "form"
        msg = str(err.get("msg", "invalid")).removeprefix("Value error, ")
        errors[name] = "required" if err.get("type") == "missing" else msg
    return FieldErrors(errors)


async def read_limited(upload: UploadFile | None, max_bytes: int) -> tuple[str, bytes]:
    """The file's name and bytes, or FieldErrors / HTTP 413 when missing or too large."""
    from lidarbench.server.limits import TooLarge

    if upload is None or not isinstance(upload, UploadFile) or not upload.filename:
        raise FieldErrors({"file": "choose a trajectory file to upload (TUM, TIERS CSV, KITTI or EuRoC)"})
    data = await upload.read(max_bytes + 1)
    if len(data) > max_bytes:
        raise TooLarge(max_bytes)
    return upload.filename, data
