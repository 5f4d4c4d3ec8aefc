"""Small physics worlds shared by the sim and eval tests."""

from __future__ import annotations


def table_world(builder, time_step: float = 0.002):
    """A SAP, hydroelastic plant in ``builder`` with a rigid 1 x 1 m table whose top is z = 0.

    Returns:
        (plant, scene_graph), not finalized.
    """
    from pydrake.geometry import (
        AddContactMaterial,
        AddRigidHydroelasticProperties,
        Box,
        ProximityProperties,
    )
    from pydrake.math import RigidTransform
    from pydrake.multibody.plant import (
        AddMultibodyPlantSceneGraph,
        ApplyMultibodyPlantConfig,
        CoulombFriction,
        MultibodyPlantConfig,
    )

    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, time_step)
    ApplyMultibodyPlantConfig(
        MultibodyPlantConfig(
            time_step=time_step,
            discrete_contact_approximation="sap",
            contact_model="hydroelastic_with_fallback",
        ),
        plant,
    )
    table = ProximityProperties()
    AddRigidHydroelasticProperties(0.01, table)
    AddContactMaterial(1.0, None, CoulombFriction(1.0, 1.0), table)
    plant.RegisterCollisionGeometry(
        plant.world_body(), RigidTransform([0, 0, -0.05]), Box(1, 1, 0.1), "table", table
    )
    return plant, scene_graph
