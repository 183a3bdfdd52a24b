"""The dashboard: ``GET /`` (the page) and ``GET /static/{name}`` (its scripts, styles and
uPlot), from the package's static folder and nowhere else."""

from __future__ import annotations

from importlib import resources
from mimetypes import guess_type
from pathlib import Path

from fastapi import HTTPException
from fastapi.responses import FileResponse, HTMLResponse

from service.api.deps import Context
from service.api.routes.base import resource_router
from service.api.schemas import Problem

#: The files the package ships (the app serves the folder its context names: this one).
STATIC = Path(str(resources.files("service.api") / "static"))

router = resource_router("dashboard")


def _media_types(folder: Path) -> dict[str, dict[str, object]]:
    """The content types the folder's files are served with (as FileResponse guesses)."""
    kinds = {guess_type(p.name)[0] or "text/plain" for p in folder.iterdir() if p.is_file()}
    return {kind: {"schema": {"type": "string"}} for kind in sorted(kinds)}


@router.get("/", response_class=HTMLResponse, summary="the live dashboard",
            response_description="the dashboard's page")
def get_dashboard(context: Context) -> FileResponse:
    return FileResponse(context.static_dir / "index.html")


@router.get("/static/{name}", response_class=FileResponse,
            summary="one of the dashboard's files",
            responses={200: {"description": "the file", "content": _media_types(STATIC)},
                       404: {"model": Problem, "description": "no such file"}})
def get_static_file(context: Context, name: str) -> FileResponse:
    folder = context.static_dir
    try:
        path = (folder / name).resolve()
        found = path.parent == folder.resolve() and path.is_file()
    except (OSError, ValueError):  # a NUL byte, a name too long: no such file either
        found = False
    if not found:
        raise HTTPException(404, "no such file")
    return FileResponse(path)
