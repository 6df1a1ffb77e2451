"""Names of the subdomains and boundaries shared by every stage."""

BLOOD = "blood"
TISSUE = "tissue"
BOARD = "board"
ELECTRODE = "electrode"
IRRIGATION = "irrigation"  # saline inside the channel and the pores (treated as blood, model.md §3)
THERMISTOR = "thermistor"
SHAFT = "shaft"

SUBDOMAINS = (BLOOD, TISSUE, BOARD, ELECTRODE, IRRIGATION, THERMISTOR, SHAFT)
FLUID = (BLOOD, IRRIGATION)  # where blood flows


def blood_regions(backing: str) -> tuple[str, ...]:
    """The subdomains that hold blood: the chamber's, and the layer below the wall when
    ``domain.backing`` is "blood" (that layer keeps the subdomain name BOARD)."""
    return (BLOOD, BOARD) if backing == "blood" else (BLOOD,)

# boundaries: interfaces are named by the pair of subdomains they separate
ELECTRODE_BLOOD = "electrode_blood"
ELECTRODE_TISSUE = "electrode_tissue"
ELECTRODE_TOP = "electrode_top"  # electrode/shaft interface: the driven potential
IRRIGATION_INLET = "irrigation_inlet"  # top of the channel: saline enters here
IRRIGATION_WALL = "irrigation_wall"
PORE_OUTLET = "pore_outlet"
THERMISTOR_SURFACE = "thermistor_surface"
SHAFT_BLOOD = "shaft_blood"
SHAFT_TISSUE = "shaft_tissue"
TISSUE_TOP = "tissue_top"  # blood/tissue interface
BOARD_TOP = "board_top"
# outer boundaries
BLOOD_TOP = "blood_top"
BLOOD_LATERAL = "blood_lateral"
TISSUE_LATERAL = "tissue_lateral"
BOARD_LATERAL = "board_lateral"
BOARD_BOTTOM = "board_bottom"  # ground
SHAFT_EXIT = "shaft_exit"  # where the shaft leaves the domain

INTERFACES: dict[frozenset[str], str] = {
    frozenset({ELECTRODE, BLOOD}): ELECTRODE_BLOOD,
    frozenset({ELECTRODE, TISSUE}): ELECTRODE_TISSUE,
    frozenset({ELECTRODE, SHAFT}): ELECTRODE_TOP,
    frozenset({IRRIGATION, SHAFT}): IRRIGATION_INLET,
    frozenset({IRRIGATION, ELECTRODE}): IRRIGATION_WALL,
    frozenset({IRRIGATION, BLOOD}): PORE_OUTLET,
    frozenset({IRRIGATION, TISSUE}): PORE_OUTLET,
    frozenset({THERMISTOR, ELECTRODE}): THERMISTOR_SURFACE,
    frozenset({SHAFT, BLOOD}): SHAFT_BLOOD,
    frozenset({SHAFT, TISSUE}): SHAFT_TISSUE,
    frozenset({BLOOD, TISSUE}): TISSUE_TOP,
    frozenset({TISSUE, BOARD}): BOARD_TOP,
}

#: Γout of the paper: the outer boundary of blood and tissue (Robin condition −σ∇Φ·n = Φ/R)
ROBIN_BOUNDARIES = (BLOOD_TOP, BLOOD_LATERAL, TISSUE_LATERAL)
#: outer boundaries held at body temperature
BODY_TEMPERATURE_BOUNDARIES = (BLOOD_TOP, BLOOD_LATERAL, TISSUE_LATERAL, BOARD_LATERAL, BOARD_BOTTOM)
#: boundaries of the tissue that face the electrode or the blood (the tissue's upper surface)
TISSUE_UPPER_SURFACE = (TISSUE_TOP, ELECTRODE_TISSUE, SHAFT_TISSUE, PORE_OUTLET)
