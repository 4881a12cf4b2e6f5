"""The web page at /: server-rendered HTML (to be written)."""
from __future__ import annotations

from fastapi import APIRouter

router = APIRouter(tags=["pages"], include_in_schema=False)
