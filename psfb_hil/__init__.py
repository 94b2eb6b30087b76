"""psfb-hil: hardware-in-the-loop control of tendon-driven robots and a maglev over CAN (Okur 2016).

One import namespace. The repository keeps the design card's top-level folders, and each is
a subpackage of `psfb_hil` through a symbolic link in this folder:

    hil/ -> psfb_hil.hil          drivers/ -> psfb_hil.drivers      controllers/ -> psfb_hil.controllers
    virtual_rig/ -> psfb_hil.virtual_rig   models/ -> psfb_hil.models
    dbc/ -> psfb_hil.dbc (the DBC files)   configs/ -> psfb_hil.configs (the YAML experiments)

An installed wheel holds only `psfb_hil` (real folders: the build copies through the links);
a checkout imports the very same names with no import hook, so python, mypy and an editor all
see one namespace (docs/architecture.md "One import namespace").

`python -m psfb_hil ...` is the `hil` command.
"""
__version__ = "0.1.0"
