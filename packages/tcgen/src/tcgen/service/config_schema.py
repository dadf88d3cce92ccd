"""The JSON Schema of a job's `config`, exactly what the server accepts: the OpenAPI document
shows it, and every request's config is checked against it, so a client that follows the
document is never refused and one that does not is always refused (schemathesis tests both).

The generator's own checks (GeneratorConfig) run first, for their messages; the schema then
also refuses what they let through but the document does not promise ("04", " 6").
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from jsonschema import Draft202012Validator

from ..config import (
    CAMERA_PRESETS,
    MAX_PARTS,
    MAX_SIDE,
    MIN_PARTS,
    MIN_SIDE,
    NOISE_MODELS,
    RENDERERS,
)
from ..echo import ECHO_LIMIT, echo
from .errors import ApiError

# 32..4096 without leading zeros, as a regular expression
_SIDE = r"(?:3[2-9]|[4-9][0-9]|[1-9][0-9]{2}|[1-3][0-9]{3}|40[0-8][0-9]|409[0-6])"
assert (MIN_SIDE, MAX_SIDE) == (32, 4096), "_SIDE spells out this range"
_RANGES = [(lo, hi) for lo in range(MIN_PARTS, MAX_PARTS + 1) for hi in range(lo, MAX_PARTS + 1)]
_UNIT = {"type": "number", "minimum": 0, "exclusiveMaximum": 1}


def mesh_folders(meshes_root: Path) -> list[str]:
    """The folders of DATA/meshes a job may name (`models.MESH_DIR_NAME` names only)."""
    from .models import MESH_DIR_NAME

    if not meshes_root.is_dir():
        return []
    return sorted(
        p.name for p in meshes_root.iterdir() if p.is_dir() and MESH_DIR_NAME.fullmatch(p.name)
    )


def config_schema(meshes: list[str]) -> dict[str, Any]:
    """The schema of `config` on a server whose DATA/meshes holds these folders."""
    return {
        "type": "object",
        "additionalProperties": False,
        "description": "generator config; missing keys take their defaults",
        "properties": {
            "parts": {
                "description": f"parts per scene: a range like '3-6' within {MIN_PARTS}-"
                f"{MAX_PARTS}, [3, 6], or one count",
                "anyOf": [
                    {
                        "type": "string",
                        "enum": [f"{a}-{b}" for a, b in _RANGES]
                        + [str(k) for k in range(MIN_PARTS, MAX_PARTS + 1)],
                    },
                    {"type": "integer", "minimum": MIN_PARTS, "maximum": MAX_PARTS},
                    {"type": "array", "enum": [[a, b] for a, b in _RANGES]},
                ],
            },
            "camera": {"description": "camera preset", "enum": list(CAMERA_PRESETS)},
            "resolution": {
                "description": f"'WIDTHxHEIGHT' or [W, H], {MIN_SIDE}..{MAX_SIDE} pixels a "
                "side; null: the camera's own",
                "anyOf": [
                    {"type": "string", "pattern": f"^{_SIDE}[xX]{_SIDE}$"},
                    {
                        "type": "array",
                        "items": {"type": "integer", "minimum": MIN_SIDE, "maximum": MAX_SIDE},
                        "minItems": 2,
                        "maxItems": 2,
                    },
                    {"type": "null"},
                ],
            },
            "noise": {"description": "depth noise model", "enum": list(NOISE_MODELS)},
            "renderer": {"description": "depth renderer", "enum": list(RENDERERS)},
            "margin": {"description": "lead of the target pair over the runner-up", **_UNIT},
            "min_fitness": {"description": "lowest fitness of a target pair", **_UNIT},
            "meshes": {
                "description": "a folder of DATA/meshes on the server, never a path",
                "anyOf": [{"enum": meshes}, {"type": "null"}] if meshes else [{"type": "null"}],
            },
        },
    }


def check_config(config: Any, meshes_root: Path) -> None:
    """ApiError 422 naming the key if `config` is not what the schema allows."""
    schema = config_schema(mesh_folders(meshes_root))
    error = next(iter(Draft202012Validator(schema).iter_errors(config)), None)
    if error is None:
        return
    if error.validator == "additionalProperties":
        key = str(next(k for k in config if k not in schema["properties"]))[:ECHO_LIMIT]
        known = ", ".join(sorted(schema["properties"]))
        raise ApiError(
            422, f"config.{key}: unknown config key; known keys: {known}", f"config.{key}"
        )
    path = [str(p) for p in error.absolute_path]
    if not path:
        raise ApiError(422, f"config: {echo(config)} is not an object of generator keys", "config")
    field = f"config.{path[0]}"
    what = schema["properties"][path[0]]["description"]
    raise ApiError(422, f"{field}: {echo(config[path[0]])} is not valid: {what}", field)
