"""The receiver meshes of every mesh mode, with the surface values on them.

Uniform, two-level and adaptive meshes are all made here, so every mode's
vertices get the same reflectance: the material's, or its texture sampled at
the vertex (:func:`radiosity_usd.surface_values.apply_textures`).
"""

from __future__ import annotations

from ..meshing import ReceiverMesh, assemble_mesh, build_nested_meshes, build_receiver_mesh
from ..settings import Settings
from ..surface_values import apply_textures


def uniform_mesh(scene, settings: Settings, max_edge: float | None = None) -> ReceiverMesh:
    """Every element edge at most ``max_edge`` (default ``settings.max_edge``)."""
    mesh = build_receiver_mesh(scene, settings.max_edge if max_edge is None else max_edge,
                               crease_angle_deg=settings.crease_angle,
                               max_subsource_power=settings.max_subsource_power, min_area=settings.area_threshold)
    apply_textures(scene, mesh)
    return mesh


def nested_meshes(scene, settings: Settings):
    """``(coarse, fine, node_parent)``: the two-level bake's meshes of one bisection forest."""
    coarse, fine, parent = build_nested_meshes(
        scene, settings.indirect_max_edge, settings.max_edge, crease_angle_deg=settings.crease_angle,
        max_subsource_power=settings.max_subsource_power, min_area=settings.area_threshold)
    apply_textures(scene, coarse)
    apply_textures(scene, fine)
    return coarse, fine, parent


def forest_mesh(scene, forest, crease_angle_deg: float) -> ReceiverMesh:
    """The mesh of a (refined) bisection forest: the adaptive mode's after every round."""
    mesh = assemble_mesh(scene, forest, crease_angle_deg)
    apply_textures(scene, mesh)
    return mesh
