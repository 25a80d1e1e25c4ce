"""The tests' SAP plant of one rod clamped at F with its end welded to a
world-fixed grasp (sim.rod.AddRod + AddRodGraspWeld, h = 2 ms)."""

from pydrake.math import RigidTransform
from pydrake.multibody.plant import AddMultibodyPlant, MultibodyPlantConfig
from pydrake.multibody.tree import FixedOffsetFrame
from pydrake.systems.framework import DiagramBuilder

from drake_shapeservo.scenario import RodConfig
from drake_shapeservo.sim.rod import AddRod, AddRodGraspWeld

TIME_STEP = 0.002
"""The plant's step, s."""


def BuildWeldedRod(
    config: RodConfig, X_WF: RigidTransform, X_WG: RigidTransform
):
    """(diagram, plant, rod): the rod clamped at X_WF (W, m), its end G
    welded at X_WG, the plant finalized."""
    builder = DiagramBuilder()
    plant, _ = AddMultibodyPlant(
        MultibodyPlantConfig(
            time_step=TIME_STEP, discrete_contact_approximation="sap"
        ),
        builder,
    )
    rod = AddRod(plant, config, X_PF=X_WF)
    grasp = plant.AddFrame(FixedOffsetFrame("grasp", plant.world_frame(), X_WG))
    AddRodGraspWeld(plant, rod, grasp)
    plant.Finalize()
    return builder.Build(), plant, rod
