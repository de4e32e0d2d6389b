"""Bake options the benchmarks compare the add-on's defaults against."""


def equal_cost_options(h: float) -> dict:
    """bake_adaptive.bake_iter keywords for the adaptive map at the cost of the uniform lattice
    of spacing h: root cells 2h whose 27-point tests are exactly that lattice's points, and no
    level below (leaves of size h): the test only decides which leaves are hard."""
    return {"root": 2.0 * h, "min_cell": h, "budget": "uniform", "screen": False}
