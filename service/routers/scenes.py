"""``/scenes`` CRUD: store a scene once under a unique name, then plan against it by id."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Query, Response

from servoplan.contract.errors import InvalidRequest
from servoplan.robot.scene import Scene
from servoplan.service.deps import SceneDep, SettingsDep, StoreDep
from servoplan.service.schemas import SceneCreate, ScenePublic, ScenesPublic, SceneUpdate, error_responses
from servoplan.service.settings import Settings

router = APIRouter(prefix="/scenes", tags=["scenes"], responses=error_responses(401))


def check_scene_limits(scene: Scene, settings: Settings, field: str = "scene") -> None:
    """Refuse scenes with more obstacles or polygons than the service allows."""
    if len(scene.obstacles) > settings.max_obstacles:
        raise InvalidRequest(f"at most {settings.max_obstacles} obstacles", field=f"{field}.obstacles")
    if len(scene.polygons) > settings.max_obstacles:
        raise InvalidRequest(f"at most {settings.max_obstacles} polygons", field=f"{field}.polygons")


@router.post("", status_code=201, response_model=ScenePublic, response_model_exclude_none=True,
             responses=error_responses(409, 413, 422))
def create_scene(body: SceneCreate, store: StoreDep, settings: SettingsDep) -> Any:
    """Store a scene under a new name."""
    check_scene_limits(body.scene, settings)
    return store.create_scene(name=body.name, scene=body.scene.to_json(), digest=body.scene.digest(),
                              max_scenes=settings.max_scenes)


@router.get("", response_model=ScenesPublic, response_model_exclude_none=True, responses=error_responses(422))
def list_scenes(
    store: StoreDep,
    offset: Annotated[int, Query(ge=0, le=10**9)] = 0,
    limit: Annotated[int, Query(ge=1, le=1000)] = 100,
) -> Any:
    """A page of stored scenes (oldest first)."""
    data, count = store.list_scenes(offset=offset, limit=limit)
    return {"data": data, "count": count}


@router.get("/{scene_id}", response_model=ScenePublic, response_model_exclude_none=True,
            responses=error_responses(404, 422))
def get_scene(scene: SceneDep) -> Any:
    """One stored scene."""
    return scene


@router.put("/{scene_id}", response_model=ScenePublic, response_model_exclude_none=True,
            responses=error_responses(404, 409, 413, 422))
def update_scene(scene: SceneDep, body: SceneUpdate, store: StoreDep, settings: SettingsDep) -> Any:
    """Rename a scene and/or replace its content."""
    if body.scene is not None:
        check_scene_limits(body.scene, settings)
    return store.update_scene(
        scene["id"], name=body.name,
        scene=body.scene.to_json() if body.scene is not None else None,
        digest=body.scene.digest() if body.scene is not None else None,
    )


@router.delete("/{scene_id}", status_code=204, response_class=Response, responses=error_responses(404, 422))
def delete_scene(scene: SceneDep, store: StoreDep) -> Response:
    """Delete a stored scene."""
    store.delete_scene(scene["id"])
    return Response(status_code=204)
