"""The panel's words: a label a person reads and a tooltip that says when to choose it, for every
choice the add-on offers (``props`` builds its enums from these; the command line keeps the
identifiers). One home, so that the panel, the operators' reports and the tests agree."""
from __future__ import annotations

#: Offset-map layouts (``core.bake.LAYOUTS``).
LAYOUTS = {
    "cos_dxdy": ("Offset and Tilt (3 channels)",
                 "Recommended: the exact method with no sine and no normalization; in EEVEE, renormalized, it "
                 "equals normal mapping"),
    "cos_sin_tilt": ("Offset, Sine and Tilt (4 channels)",
                     "Also stores the sine, so every method reads it; one channel more than Offset and Tilt"),
    "cos_tilt": ("Offset and Tilt Direction (3 channels)",
                 "For the signed and exact methods with a computed sine"),
    "cos_sin": ("Offset and Sine (2 channels)",
                "The isotropic method with its sine stored; no tilt, so no signed or exact method"),
    "cos": ("Offset Only (1 channel, the paper's)",
            "The paper's smallest map: the isotropic method only"),
    "normal": ("Normal Map (3 channels)",
               "The tangent-space normal map itself: read and filtered as normal mapping reads it, so "
               "renormalized it equals normal mapping in every engine; Convert uses the artist's own map"),
}

#: File formats of a baked map (``core.imageio.FORMATS``).
FORMATS = {
    "exr": ("OpenEXR, 32-bit Float", "Exact: choose it unless file size matters"),
    "exr-half": ("OpenEXR, 16-bit Half", "Half the size of 32-bit float, about three decimal digits"),
    "png16": ("PNG, 16-bit", "Lossless integers, exact to 1/65535, and opens everywhere"),
    "tiff16": ("TIFF, 16-bit", "As PNG 16-bit, for pipelines that prefer TIFF"),
    "png8": ("PNG, 8-bit (coarse)", "Smallest; tilts under 3.6 degrees read as flat: previews only"),
}

#: Methods (``core.brdf.METHODS``).
METHODS = {
    "classic": ("Normal Mapping (reference)",
                "Standard normal mapping, the reference: to compare, or when all you have is a normal map"),
    "isotropic": ("Isotropic (the paper's)",
                  "The paper as written: one sign for the whole map, no tangents; visibly different on "
                  "strong relief"),
    "signed": ("Signed", "The sign from each texel's tilt: closer than isotropic; needs a map with tilt"),
    "exact": ("Exact", "Equals normal mapping without its normalization; needs a map with tilt. The default"),
}

#: Sine approximations (``core.sines.SINE_NAMES``).
SINES = {
    "exact": ("Exact (square root)", "One square root: exact; choose it unless another is measured faster here"),
    "lut": ("Lookup Table (256 samples)", "A table of the sine, linearly interpolated: no square root"),
    "cubic": ("Piecewise Cubic (the paper's)", "The paper's four-range cubic with its published coefficients"),
    "heron4": ("Heron, Four Steps (the paper's)", "The paper's eq. 8: four Heron steps in one division"),
    "heron2": ("Heron, Two Steps (the paper's)", "The paper's Table 1: two Heron steps from range seeds"),
    "cubic_u": ("Piecewise Cubic in 1 - cos", "Ours: a minimax cubic, three ranges, closer than the paper's"),
    "heron2_tuned": ("Heron, One Step, Tuned Seeds", "Ours: one Heron step from minimax linear seeds"),
    "rsqrt2": ("Reciprocal Square Root, No Division", "Ours: two Newton steps on 1/sqrt, no division"),
}

#: What a variant does with a filtered (mip-mapped) map (``core.brdf.FILTERED``).
FILTERED = {
    "none": ("As Baked", "Use the map as it comes: right where it is not minified (Cycles reads packed maps "
                         "texel by texel)"),
    "renormalize": ("Renormalize", "Exact method: renormalize the averaged offset where EEVEE or OSL "
                                   "mip-maps a minified map"),
    "toksvig": ("Renormalize and Widen (Toksvig)",
                "Normal mapping and exact: renormalize and widen the highlight by how much the map "
                "averaged away, for glossy minified maps"),
}

#: Slope filters of a height bake (``core.bake.FILTERS``).
FILTERS = {
    "central": ("Central Differences", "Two neighbours a slope: the sharpest, for clean height maps"),
    "sobel": ("Sobel", "Smooths across each slope (1-2-1): for noisy or scanned height maps"),
    "scharr": ("Scharr", "Smooths like Sobel, with better rotational symmetry: for fine diagonal detail"),
}

#: What a height bake reads past the image's edge (``core.bake.EDGES``).
EDGES = {
    "wrap": ("Wrap (tiling)", "Edges read the opposite side: for seamless, tiling textures"),
    "clamp": ("Clamp (no tiling)", "Edges repeat their last texel: for maps that do not tile"),
}

#: Material backends (``material.BACKENDS`` and Auto). Shadows are where they differ most.
BACKENDS = {
    "AUTO": ("Auto", "Nodes for EEVEE and Cycles on a GPU (each engine's own shadows), OSL for Cycles on the "
                     "CPU (traced shadows)"),
    "osl": ("OSL", "The OSL script node: Cycles on the CPU, with traced shadows. No shadows on a GPU: OSL runs "
                   "there only with OptiX, whose trace() finds nothing"),
    "nodes": ("Nodes", "A node tree built for this material's choice: EEVEE, and Cycles on the CPU or any GPU, "
                       "each shadowing it with its own lamps"),
    "nodes_generic": ("Nodes (switchable)", "The generic Perturbed BRDF group: every method and sine selectable "
                                            "on the node (shadows as Nodes)"),
}
#: What Create Material and Convert say of a node backend's shadows.
NODE_SHADOWS_NOTE = ("node materials receive the engine's own shadows: Cycles' shadow rays (on the CPU and every "
                     "GPU) and EEVEE's shadow maps; the OSL backend traces its own, on the CPU only (OptiX's "
                     "trace() finds nothing)")


def items(table: dict[str, tuple[str, str]], names) -> list[tuple[str, str, str]]:
    """Blender enum items of ``names`` in their order, labels and tooltips from ``table``; a name
    the table lacks is an error here, not an unlabelled item in the panel."""
    missing = [n for n in names if n not in table]
    if missing:
        raise KeyError(f"no panel words for {', '.join(missing)}")
    return [(n, *table[n]) for n in names]
