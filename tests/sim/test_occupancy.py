import numpy as np

from hamron.sim.occupancy import occupancy_grid
from hamron.sim.simulator import border_walls


def test_grid_marks_obstacles_and_walls():
    g = occupancy_grid(12.0, np.array([[1.0, 2.0, 0.5]]), border_walls(6.0), resolution=0.1)
    assert g.occupied.shape == (120, 120)
    r, c = g.world_to_cell(np.array([1.0, 2.0]))
    assert g.occupied[r, c]
    r, c = g.world_to_cell(np.array([0.0, 0.0]))
    assert not g.occupied[r, c]
    assert g.occupied[0].all() and g.occupied[-1].all() and g.occupied[:, 0].all()  # border walls
    # Area of the disc ~ number of covered cells (the exact cover rule over-counts the rim only).
    inner = g.occupied[1:-1, 1:-1].sum() * 0.01
    assert np.pi * 0.25 <= inner <= np.pi * 0.6**2


def test_thin_diagonal_wall_leaves_a_connected_line():
    g = occupancy_grid(4.0, np.zeros((0, 3)), np.array([[-1.5, -1.5, 1.5, 1.2]]), resolution=0.1)
    cols = np.nonzero(g.occupied.any(axis=0))[0]
    assert len(cols) == cols.max() - cols.min() + 1  # no gap a ray could slip through


def test_humans_optional():
    h = np.array([[0.0, 0.0, 0.3]])
    assert occupancy_grid(4.0, np.zeros((0, 3)), np.zeros((0, 4)), 0.1, humans=h).occupied.any()
    assert not occupancy_grid(4.0, np.zeros((0, 3)), np.zeros((0, 4)), 0.1).occupied.any()
