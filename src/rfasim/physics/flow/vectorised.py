"""Vectorised (numpy) assembly of the P1/P1 Oseen operator on straight tetrahedra."""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import ngsolve as ng
import numpy as np

from rfasim.geometry.meshing import vertex_positions
from rfasim.physics.fem import entry_positions
from rfasim.physics.flow.stabilisation import viscous_length


class TetP1Operator:
    """Vectorised (numpy) assembly of the same P1/P1 SUPG/PSPG/LSIC Oseen operator on
    straight-sided tetrahedra, written into the values of an NGSolve matrix of ``space``.

    About 10× faster than the symbolic assembly, whose cost is dominated by differentiating the
    stabilisation terms with respect to 17 × 17 proxy components (docs/flow.md). Differences to
    :meth:`StabilisedNavierStokes._form`: the element geometry is affine (the momentum
    equation; the conservative projection uses the curved mesh) and τ_M, τ_C are evaluated
    with the wind at the element centroid. Mass, convection and SUPG integrals of products of
    P1 functions are exact."""

    def __init__(self, mesh: ng.Mesh, space: ng.FESpace, definedon: str, nu: float, viscous_length_kind: str):
        ngmesh = mesh.ngmesh
        elements = ngmesh.Elements3D().NumPy()
        materials = set(definedon.split("|"))
        inside = np.array([ngmesh.GetMaterial(int(i)) in materials for i in range(1, ngmesh.GetNDomains() + 1)])
        keep = inside[elements["index"] - 1]
        nodes = elements["nodes"][keep][:, :4].astype(np.int64) - 1
        self.nodes = nodes
        self.nu = nu
        x = vertex_positions(mesh)[nodes]  # (ne, 4, 3), on the moved mesh if it is deformed
        jac = np.stack([x[:, k] - x[:, 0] for k in (1, 2, 3)], axis=2)  # columns x_k − x_0
        det = np.linalg.det(jac)
        inv = np.linalg.inv(jac)  # rows: gradients of λ_1..λ_3
        grads = np.concatenate([-inv.sum(axis=1, keepdims=True), inv], axis=1)  # (ne, 4, 3)
        self.grads = grads
        self.volume = np.abs(det) / 6
        self.stiffness = self.volume[:, None, None] * (grads @ grads.transpose(0, 2, 1))  # ∫ ∇φ_i·∇φ_j
        self.h = np.abs(det) ** (1 / 3)  # ngsolve's specialcf.mesh_size on a tetrahedron
        self.h_nu = viscous_length(self.h, 1 / np.linalg.norm(grads, axis=2).max(axis=1), 3, viscous_length_kind)
        scalar_ndof = space.components[0].ndof // 3
        self.scalar_ndof = scalar_ndof
        dofs = np.concatenate([nodes + c * scalar_ndof for c in range(4)], axis=1)  # (ne, 16): u_x, u_y, u_z, p
        self.dofs = dofs
        self.mass_hat = (np.ones((4, 4)) + np.eye(4)) / 20
        # positions of the 16 × 16 element entries in the CSR values of the NGSolve matrix
        structure = ng.BilinearForm(space)
        (u, p), (v, q) = space.TnT()
        structure += (u * v + p * q) * ng.dx
        structure.Assemble()
        self.matrix = structure.mat
        rows, columns = np.broadcast_arrays(dofs[:, :, None], dofs[:, None, :])  # [element, row (test), column (trial)]
        self.positions = entry_positions(self.matrix, rows.ravel(), columns.ravel()).reshape(len(nodes), -1)  # (ne, 256)
        self.nze = len(self.matrix.AsVector())
        # element chunks computed on parallel threads (numpy releases the GIL in its kernels);
        # ~4 chunks per thread keep the temporaries small
        threads = max(1, ng.GetNumThreads())
        bounds = np.linspace(0, len(nodes), 4 * threads + 1).astype(int)
        self.chunks = [slice(a, b) for a, b in zip(bounds[:-1], bounds[1:]) if b > a]
        self.threads = threads
        self.backflow = None

    def set_backflow_faces(self, mesh: ng.Mesh, triangles: np.ndarray, normals: np.ndarray) -> None:
        """Stabilise the do-nothing boundary against backflow on ``triangles`` ((nf, 3) vertex
        numbers, 0-based; ``normals`` (nf, 3) unit, out of the fluid): the directional do-nothing
        condition ν∂u/∂n − p n − ½ (w·n)⁻ u = 0 (Braack & Mucha 2014), i.e. the term
        −½ ∫ (w·n)⁻ u·v ds with (a)⁻ = min(a, 0) and the wind at the face centroid. It does nothing
        where the fluid leaves (w·n ≥ 0); where a wake re-enters, it takes out the kinetic energy
        ½ (w·n) |u|² that the convective term would bring in, which otherwise grows without bound."""
        x = vertex_positions(mesh)[triangles]
        area = 0.5 * np.linalg.norm(np.cross(x[:, 1] - x[:, 0], x[:, 2] - x[:, 0]), axis=1)
        dofs = np.concatenate([triangles + c * self.scalar_ndof for c in range(3)], axis=1)  # (nf, 9)
        blocks = [dofs[:, 3 * c:3 * c + 3] for c in range(3)]
        rows = np.concatenate([np.broadcast_to(b[:, :, None], (len(b), 3, 3)) for b in blocks], axis=1)  # (nf, 9, 3)
        columns = np.concatenate([np.broadcast_to(b[:, None, :], (len(b), 3, 3)) for b in blocks], axis=1)
        self.backflow = {
            "dofs": dofs,
            "normals": np.asarray(normals, dtype=float),
            "mass": area[:, None, None] * (np.ones((3, 3)) + np.eye(3)) / 12,  # ∫ φ_i φ_j ds
            "positions": entry_positions(self.matrix, rows.ravel(), columns.ravel()).reshape(len(triangles), -1),
        }

    def _backflow_values(self, values: np.ndarray) -> np.ndarray:
        """The backflow term's entries at :attr:`backflow`'s positions (wind = ``values``' velocity)."""
        b = self.backflow
        wind = values[b["dofs"]].reshape(-1, 3, 3).mean(axis=2)  # centroid velocity, (nf, 3 components)
        weight = -0.5 * np.minimum((wind * b["normals"]).sum(axis=1), 0.0)
        block = weight[:, None, None] * b["mass"]
        return np.tile(block, (1, 3, 1))  # the same (3, 3) block for u_x, u_y, u_z

    def _element_system(self, wind: np.ndarray, inv_dt: float, elements: slice = slice(None)):
        """(ne, 16, 16) element matrices [test, trial] of the operator and (ne, 16) element
        right-hand sides inv_dt·(∫ u_prev·(v + τ_M (w·∇)v) + τ_M ∫ u_prev·∇q) for ``elements``,
        with u_prev = w = ``wind`` ((ne, 4 nodes, 3) nodal velocity). Dofs per element:
        u_x, u_y, u_z, p at the 4 vertices, component-major."""
        g, vol, h, h_nu, nu = self.grads[elements], self.volume[elements], self.h[elements], self.h_nu[elements], self.nu
        ne = len(vol)
        w = wind
        centre = w.mean(axis=1)
        speed = np.sqrt((centre**2).sum(axis=1))
        tau_m = 1 / np.sqrt((2 * inv_dt) ** 2 + (2 * speed / h) ** 2 + 9 * (4 * nu / h_nu**2) ** 2)
        tau_c = h**2 / (6 * tau_m)
        quarter = vol / 4  # ∫ φ_i
        mass = vol[:, None, None] * self.mass_hat  # ∫ φ_i φ_j
        wg = w @ g.transpose(0, 2, 1)  # [k, j] = w_k · ∇φ_j
        conv = mass @ wg  # [i, j] = ∫ φ_i (w·∇φ_j)
        supg = wg.transpose(0, 2, 1) @ conv  # ∫ (w·∇φ_i)(w·∇φ_j) = Σ_kl (w_k·∇φ_i) M_kl (w_l·∇φ_j)
        stiff = self.stiffness[elements]  # ∫ ∇φ_i·∇φ_j
        mean_conv = quarter[:, None] * wg.sum(axis=1)  # [j] = ∫ w·∇φ_j
        tm = tau_m[:, None, None]
        time_vv = inv_dt * (mass + tm * conv.transpose(0, 2, 1))  # inv_dt ∫ φ_j (φ_i + τ_M w·∇φ_i)
        block = time_vv + conv + nu * stiff + tm * supg
        gradients = g.transpose(0, 2, 1).reshape(ne, 12)  # [4a + i] = ∂_a φ_i
        matrix = np.empty((ne, 16, 16))
        # LSIC, all nine component pairs at once: τ_C ∫ ∂_a φ_j ∂_b φ_i (trial component a, test b)
        np.multiply((tau_c * vol)[:, None, None] * gradients[:, :, None], gradients[:, None, :], out=matrix[:, :12, :12])
        for a in range(3):
            matrix[:, 4 * a:4 * a + 4, 4 * a:4 * a + 4] += block
        # pressure trial, velocity test: −∫ ∂_a φ_i ψ_j + τ ∫ ∂_a ψ_j (w·∇φ_i)
        matrix[:, :12, 12:] = ((tau_m[:, None] * mean_conv)[:, None, :, None] * g.transpose(0, 2, 1)[:, :, None, :]).reshape(
            ne, 12, 4) - (gradients * quarter[:, None])[:, :, None]
        # velocity trial, pressure test: ∫ ∂_a φ_j ψ_i + τ ∫ (inv_dt φ_j + w·∇φ_j) ∂_a ψ_i
        matrix[:, 12:, :12] = (tm[..., None] * g[:, :, :, None] * (inv_dt * quarter[:, None] + mean_conv)[:, None, None, :]).reshape(
            ne, 4, 12) + (gradients * quarter[:, None])[:, None, :]
        matrix[:, 12:, 12:] = tm * stiff
        rhs = np.empty((ne, 16))
        rhs[:, :12] = (time_vv @ w).transpose(0, 2, 1).reshape(ne, 12)
        rhs[:, 12:] = (inv_dt * tau_m * quarter)[:, None] * (g @ w.sum(axis=1)[:, :, None])[:, :, 0]
        return matrix, rhs

    def assemble(self, state: ng.BaseVector, inv_dt: float, rhs: ng.BaseVector) -> ng.BaseMatrix:
        """The operator with the wind = velocity of ``state`` (into :attr:`matrix`) and the
        right-hand side inv_dt·(u_prev, v + τ test) with u_prev = that velocity (into ``rhs``)."""
        values = state.FV().NumPy()
        previous = values[self.dofs[:, :12]]  # (ne, 12) nodal velocity, component-major
        wind = previous.reshape(-1, 3, 4).transpose(0, 2, 1)  # (ne, 4 nodes, 3)

        def chunk(elements: slice) -> tuple[np.ndarray, np.ndarray]:
            matrix, element_rhs = self._element_system(wind[elements], inv_dt, elements)
            return (np.bincount(self.positions[elements].ravel(), weights=matrix.ravel(), minlength=self.nze),
                    np.bincount(self.dofs[elements].ravel(), weights=element_rhs.ravel(), minlength=len(values)))

        with ThreadPoolExecutor(self.threads) as pool:
            parts = list(pool.map(chunk, self.chunks))
        entries = sum(part[0] for part in parts)
        if self.backflow is not None:
            entries += np.bincount(self.backflow["positions"].ravel(), weights=self._backflow_values(values).ravel(),
                                   minlength=self.nze)
        self.matrix.AsVector().FV().NumPy()[:] = entries
        rhs.FV().NumPy()[:] = sum(part[1] for part in parts)
        return self.matrix
