"""The map's own polygon raster (no OpenCV): cell-centre filling, unions, and the conservative
variant the drivable area uses."""

import numpy as np

from priboot.map.scanline import fill_spans, polygon_spans, touched_spans


def _raster(spans, shape=(12, 12), origin=(0, 0)):
    image = np.zeros(shape, np.uint8)
    fill_spans(image, spans, 1, origin)
    return image


def test_a_cell_is_filled_when_its_centre_is_inside():
    square = np.array([[2.0, 3.0], [6.0, 3.0], [6.0, 5.0], [2.0, 5.0]])  # columns 2-5, rows 3-4
    image = _raster(polygon_spans([square]))
    expected = np.zeros((12, 12), np.uint8)
    expected[3:5, 2:6] = 1
    np.testing.assert_array_equal(image, expected)
    # a triangle covers about half its box, cell by cell by centre
    triangle = np.array([[0.0, 0.0], [10.0, 0.0], [0.0, 10.0]])
    image = _raster(polygon_spans([triangle]))
    rows, cols = np.mgrid[0:12, 0:12]
    np.testing.assert_array_equal(image, ((rows + 0.5) + (cols + 0.5) < 10).astype(np.uint8))


def test_overlapping_polygons_are_unioned_and_a_concave_one_keeps_its_notch():
    a = np.array([[1.0, 1.0], [6.0, 1.0], [6.0, 6.0], [1.0, 6.0]])
    b = a + 3.0
    image = _raster(polygon_spans([a, b]))
    assert image[4:6, 4:6].all()  # the overlap stays filled (even-odd across both would empty it)
    assert image.sum() == 25 + 25 - 4
    u_shape = np.array([[1.0, 1.0], [9.0, 1.0], [9.0, 9.0], [6.0, 9.0], [6.0, 4.0], [4.0, 4.0], [4.0, 9.0], [1.0, 9.0]])
    image = _raster(polygon_spans([u_shape]))
    assert not image[4:9, 4:6].any() and image[1:4, 1:9].all() and image[4:9, 1:4].all()


def test_spans_are_clipped_to_a_tile_and_touched_cells_reach_half_a_cell():
    square = np.array([[2.0, 3.0], [6.0, 3.0], [6.0, 5.0], [2.0, 5.0]])
    tile = _raster(polygon_spans([square]), shape=(2, 3), origin=(4, 3))
    np.testing.assert_array_equal(tile, [[1, 1, 0], [1, 1, 0]])
    sliver = np.array([[3.2, 3.7], [4.8, 3.7], [4.8, 4.2], [3.2, 4.2]])  # between two rows of centres
    assert not _raster(polygon_spans([sliver])).any()
    touched = _raster(touched_spans([sliver]))
    expected = np.zeros((12, 12), np.uint8)
    expected[3:5, 3:5] = 1  # within half a cell of these four centres
    np.testing.assert_array_equal(touched, expected)
