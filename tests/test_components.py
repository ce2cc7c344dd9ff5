"""mesh.topology.connected_labels against scipy's connected_components: the same labels, numbered
the same way, on random graphs (self-loops, repeated edges, isolated nodes)."""
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from pipeline.mesh.topology import connected_labels


@st.composite
def graphs(draw):
    n = draw(st.integers(1, 60))
    k = draw(st.integers(0, 120))
    ends = st.lists(st.integers(0, n - 1), min_size=k, max_size=k)
    return n, np.array(draw(ends), np.int64), np.array(draw(ends), np.int64)


@settings(max_examples=300, deadline=None)
@given(graphs())
def test_same_labels_as_scipy(graph):
    n, a, b = graph
    count, labels = connected_labels(n, a, b)
    ref_count, ref = connected_components(coo_matrix((np.ones(a.size), (a, b)), shape=(n, n)), directed=False)
    assert count == ref_count
    assert labels.dtype == np.int64 and np.array_equal(labels, ref)


def test_a_long_chain_in_reverse_is_one_component():
    n = 100_000
    a = np.arange(n - 1, 0, -1)
    count, labels = connected_labels(n, a, a - 1)
    assert count == 1 and not labels.any()


def test_bad_edges_are_refused():
    with pytest.raises(ValueError, match="outside"):
        connected_labels(3, np.array([0, 3]), np.array([1, 2]))
    with pytest.raises(ValueError, match="ends"):
        connected_labels(3, np.array([0, 1]), np.array([1]))
    assert connected_labels(0, np.zeros(0, np.int64), np.zeros(0, np.int64))[0] == 0
