"""Sequences: the manifest's entries and the local digital twins, with local artifacts; the
hidden-ground-truth setting; ground truth."""

from __future__ import annotations

from fastapi import APIRouter, HTTPException
from fastapi.responses import PlainTextResponse
from lidarbench.server.catalog import hidden_sequences, is_hidden, set_hidden
from lidarbench.server.deps import AdminUser, CatalogDep, SessionDep, SettingsDep
from lidarbench.server.schemas import SequenceOut, SequencePatch, error_responses
from lidarbench.server.scoring import NotScorable, load_ground_truth
from lidarbench.server.views import sequence_or_404, sequence_out, sequences_out

router = APIRouter(prefix="/api/sequences", tags=["sequences"])


@router.get("", response_model=list[SequenceOut])
def list_sequences(session: SessionDep, settings: SettingsDep, catalog: CatalogDep) -> list[SequenceOut]:
    """The dataset manifest's sequences, then the digital twins under <data>/sequences/ (digital_twin: true)."""
    return sequences_out(catalog, settings, hidden_sequences(session))


@router.get("/{name}", response_model=SequenceOut, responses=error_responses(404))
def get_sequence(name: str, session: SessionDep, settings: SettingsDep, catalog: CatalogDep) -> SequenceOut:
    seq = sequence_or_404(catalog, name)
    return sequence_out(seq, settings, hidden_sequences(session), catalog.twin(seq.name))


@router.patch("/{name}", response_model=SequenceOut, responses=error_responses(401, 403, 404, 422, 429))
def patch_sequence(name: str, patch: SequencePatch, _admin: AdminUser, session: SessionDep,
                   settings: SettingsDep, catalog: CatalogDep) -> SequenceOut:
    """Admin: hide a sequence's ground truth (it is still scored on the server, never served)."""
    seq = sequence_or_404(catalog, name)
    set_hidden(session, seq, patch.hidden_ground_truth)
    return sequence_out(seq, settings, hidden_sequences(session), catalog.twin(seq.name))


@router.get("/{name}/groundtruth", response_class=PlainTextResponse,
            responses={200: {"content": {"text/plain": {"schema": {"type": "string"}}},
                             "description": "TUM file: stamp x y z qx qy qz qw"}, **error_responses(403, 404, 409)})
def get_ground_truth(name: str, session: SessionDep, catalog: CatalogDep) -> PlainTextResponse:
    """The ground truth used for scoring, as a TUM file (not for hidden-ground-truth sequences)."""
    seq = sequence_or_404(catalog, name)
    if is_hidden(session, seq.name):
        raise HTTPException(403, f"the ground truth of {seq.name} is hidden: submissions are scored on the server")
    try:
        gt_file, traj = load_ground_truth(catalog, seq.name)
    except NotScorable as e:
        raise HTTPException(409, str(e)) from None
    lines = [f"# ground truth of {seq.name} from {gt_file.path} (TUM: stamp x y z qx qy qz qw)"]
    lines += [" ".join(f"{v:.9f}" for v in (t, *p, *q))
              for t, p, q in zip(traj.stamps, traj.positions, traj.quaternions, strict=True)]
    return PlainTextResponse("\n".join(lines) + "\n")
