"""The `trustnav sim …` command group, assembled from the sim's command modules.

Each module registers its own commands; this file only gathers them, so the world, the dataset and
the simulated vehicle can grow apart. Heavy libraries are imported inside the commands."""

import importlib

import typer

sim_app = typer.Typer(
    name="sim",
    help="The simulated warehouse: scenes, rendering, sensor checks and the simulated vehicle.",
    no_args_is_help=True,
)

_COMMAND_MODULES = ("trustnav_sim.cli_world", "trustnav_sim.cli_vehicle")

for _name in _COMMAND_MODULES:
    try:
        _module = importlib.import_module(_name)
    except ModuleNotFoundError as error:
        if error.name != _name:
            raise
        continue
    _module.register(sim_app)
