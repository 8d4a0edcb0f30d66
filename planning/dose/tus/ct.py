"""The skull's acoustics from a CT: registered to the subject's T1 (ANTs rigid, mutual
information), Hounsfield units mapped to porosity, density, speed of sound and attenuation, and
kept in the subject folder (`tus/ct_hu.nii.gz`, resampled onto the T1's grid, with
`tus/ct.json` saying where it came from). Without one the field uses the carried skull with
homogeneous cortical bone (`skull_source: "template"`).

The mapping (Aubry et al. 2003, J Acoust Soc Am 113:84, Sec. II; the porosity law later used by
Pinton et al. 2012 and Marsac et al. 2017): porosity psi = 1 - HU / 1000 (clipped to 0..1), then

    rho   = psi rho_water + (1 - psi) rho_bone_max
    c     = c_water + (c_bone_max - c_water) (1 - psi)
    alpha = alpha_min + (alpha_max - alpha_min) psi^beta

with rho_bone_max 2200 kg/m^3, c_bone_max 2900 m/s, alpha_min 0.2 dB/mm and alpha_max 8 dB/mm
at 1 MHz (scaled linearly to the transducer's frequency), beta 0.5. These constants are the
ones commonly quoted for that paper; its text was not available offline to check them, so they
are parameters (`HuMapping`) and the documentation says so. The mapping is applied only inside
the skull (between the carried inner and outer skull surfaces, dilated by a voxel so a CT
skull slightly off the carried one is still read); skin, brain and water keep their tissue
values.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from stimnav.planning.dose.tus.beam_grid import BONE, BeamGrid
from stimnav.planning.dose.tus.media import DB_PER_NEPER, TISSUES, MapMedium

CT_FILE = "tus/ct_hu.nii.gz"
CT_META = "tus/ct.json"


@dataclass(frozen=True)
class HuMapping:
    hu_max: float = 1000.0
    rho_water_kg_m3: float = 1000.0
    rho_bone_max_kg_m3: float = 2200.0
    c_water_m_s: float = 1500.0
    c_bone_max_m_s: float = 2900.0
    alpha_min_db_mm_1mhz: float = 0.2
    alpha_max_db_mm_1mhz: float = 8.0
    beta: float = 0.5

    def porosity(self, hu: np.ndarray) -> np.ndarray:
        return 1.0 - np.clip(np.asarray(hu, float) / self.hu_max, 0.0, 1.0)

    def acoustics(self, hu: np.ndarray, frequency_khz: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(c m/s, rho kg/m^3, alpha Np/mm) of Hounsfield units at the frequency."""
        psi = self.porosity(hu)
        rho = psi * self.rho_water_kg_m3 + (1 - psi) * self.rho_bone_max_kg_m3
        c = self.c_water_m_s + (self.c_bone_max_m_s - self.c_water_m_s) * (1 - psi)
        a_db_mm = self.alpha_min_db_mm_1mhz + (self.alpha_max_db_mm_1mhz - self.alpha_min_db_mm_1mhz) * psi**self.beta
        return c, rho, a_db_mm * (frequency_khz / 1000.0) / DB_PER_NEPER


MAPPING = HuMapping()


class CtError(ValueError):
    """The CT cannot be used (one line: the problem and the fix)."""


@dataclass
class SubjectCt:
    volume: object  # planning.subject.volume.Volume of HU on the T1's grid
    meta: dict


def subject_ct(subject) -> SubjectCt | None:
    p = Path(subject.folder) / CT_FILE
    if not p.is_file():
        return None
    from stimnav.planning.subject.volume import load_volume

    meta_p = Path(subject.folder) / CT_META
    meta = json.loads(meta_p.read_text()) if meta_p.is_file() else {}
    return SubjectCt(load_volume(p), meta)


def ct_key(subject) -> str:
    """Changes when the stored CT does (part of the field cache's key)."""
    p = Path(subject.folder) / CT_FILE
    if not p.is_file():
        return "no-ct"
    st = p.stat()
    return hashlib.sha256(f"{st.st_size}|{st.st_mtime_ns}|{asdict(MAPPING)}".encode()).hexdigest()[:16]


def ct_medium(ct: SubjectCt, labels: np.ndarray, grid: BeamGrid, image_from_beam: np.ndarray,
              frequency_khz: float, mapping: HuMapping = MAPPING) -> MapMedium:
    """Tissue values everywhere, the CT's bone mapping over the skull label (dilated one voxel)."""
    import scipy.ndimage

    table = np.array([[t.c_m_s, t.rho_kg_m3, t.alpha_np_mm(frequency_khz)] for t in TISSUES], np.float32)
    c = table[labels, 0]
    rho = table[labels, 1]
    alpha = table[labels, 2]
    bone = scipy.ndimage.binary_dilation(labels == BONE, iterations=1)
    idx = np.argwhere(bone)
    if len(idx):
        pts_beam = grid.beam_points(idx)
        pts = pts_beam @ image_from_beam[:3, :3].T + image_from_beam[:3, 3]
        hu = ct.volume.sample(pts, order=1)
        cb, rb, ab = mapping.acoustics(hu, frequency_khz)
        # the dilated rim keeps its tissue where the CT says soft tissue (HU <= 0: porosity 1)
        soft = hu <= 0
        k, j, i = idx.T
        c[k, j, i] = np.where(soft, c[k, j, i], cb)
        rho[k, j, i] = np.where(soft, rho[k, j, i], rb)
        alpha[k, j, i] = np.where(soft, alpha[k, j, i], ab)
    return MapMedium(c.astype(np.float32), rho.astype(np.float32), alpha.astype(np.float32), labels)


def register_ct(ct_path: Path, t1_path: Path) -> tuple[np.ndarray, object, dict]:
    """Rigid CT -> T1 registration (ANTs, mutual information). Returns (t1_from_ct: 4x4 in
    image mm, mapping points of the CT's world frame into the T1's; the CT's HU resampled onto
    the T1's grid as a numpy array; a summary)."""
    import ants

    from stimnav.planning.subject.volume import load_volume

    try:
        ct_vol = load_volume(ct_path)
    except ValueError as e:
        raise CtError(f"CT {ct_path}: {e}") from None
    hu = ct_vol.data
    if not (np.nanmax(hu) > 300 and np.nanmin(hu) < -200):
        raise CtError(f"CT {ct_path}: values {np.nanmin(hu):.0f}..{np.nanmax(hu):.0f} do not look like Hounsfield units "
                      "(air ~ -1000, bone > 300): give the CT in HU")
    fixed = ants.image_read(str(t1_path))
    moving = ants.image_read(str(ct_path))
    # a soft-tissue window for the metric (bone dominates raw HU; the T1 sees the head's outline),
    # shifted to start at 0: ANTs starts from the images' centres of mass, intensity-weighted, and
    # a negative background (air at -200) puts the CT's far off the head (on the synthetic CT: 5 of
    # 16 runs ended 70-170 mm away)
    moving_w = moving.new_image_like(np.clip(moving.numpy(), -200.0, 1500.0) + 200.0)
    shrink = _shrink_factors(float(min(fixed.spacing)))
    head_t1 = _head_mask(fixed.numpy())
    best = None
    # the head outlines must agree, else the registration is tried again with another seed (the
    # metric's sample jitter and the optimiser's scales come from it)
    for seed in (1, 2, 3):
        reg = _rigid(ants, fixed, moving_w, shrink, seed)
        warped = ants.apply_transforms(fixed=fixed, moving=moving, transformlist=reg["fwdtransforms"],
                                       interpolator="linear", defaultvalue=-1000.0)
        hu_t1 = warped.numpy().astype(np.float32)
        dice = _dice(head_t1, _head_mask_ct(hu_t1))
        if best is None or dice > best[0]:
            best = (dice, reg, hu_t1, seed)
        if dice >= DICE_OK:
            break
    dice, reg, hu_t1, seed = best
    if dice < DICE_OK:
        raise CtError(f"CT {ct_path}: the rigid registration to the T1 did not line up the heads (outline overlap "
                      f"{dice:.2f} < {DICE_OK}): check that the CT and the T1 are the same person's head, whole, in HU")
    t1_from_ct = _world_matrix(reg["fwdtransforms"][0])
    return t1_from_ct, hu_t1, {"metric": "mattes MI", "transform": "rigid", "head_overlap_dice": dice, "seed": seed}


DICE_OK = 0.9


LEVELS_MM = (8.0, 4.0)  # a rigid fit of two whole heads needs no finer level (a third at 2 mm on the
# synthetic CT cost 4x the time and moved the result by < 0.05 mm)
SMOOTHING_MM = (4.0, 2.0)


def _shrink_factors(voxel_mm: float) -> tuple[int, ...]:
    """LEVELS_MM whatever the T1's voxel: the cost stays that of a 4 mm grid on a 1 mm T1."""
    return tuple(max(1, round(level / voxel_mm)) for level in LEVELS_MM)


def _rigid(ants, fixed, moving, shrink, seed: int) -> dict:
    """Mattes mutual information over every voxel (a sampled half left 1-3 mm of run-to-run
    scatter)."""
    from stimnav.planning.subject.mni import ants_seed

    with ants_seed(seed):
        return ants.registration(fixed=fixed, moving=moving, type_of_transform="Rigid", aff_metric="mattes",
                                 aff_sampling=64, aff_random_sampling_rate=1.0, aff_iterations=(200, 200),
                                 aff_shrink_factors=shrink, aff_smoothing_sigmas=SMOOTHING_MM, smoothing_in_mm=True)


def _head_mask(t1: np.ndarray) -> np.ndarray:
    """The head in a T1: above half Otsu's threshold, holes filled (the skull's dark band inside)."""
    import scipy.ndimage
    from skimage.filters import threshold_otsu

    m = t1 > 0.5 * threshold_otsu(t1[np.isfinite(t1)])
    return scipy.ndimage.binary_fill_holes(scipy.ndimage.binary_closing(m, iterations=2))


def _head_mask_ct(hu: np.ndarray) -> np.ndarray:
    import scipy.ndimage

    return scipy.ndimage.binary_fill_holes(hu > -300.0)


def _dice(a: np.ndarray, b: np.ndarray) -> float:
    return float(2.0 * (a & b).sum() / max(a.sum() + b.sum(), 1))


def _world_matrix(tx_file: str) -> np.ndarray:
    """The 4x4 RAS mm map of an ANTs rigid transform file from the moving (CT) world to the fixed
    (T1) world. ANTs stores fixed_lps -> moving_lps (the resampling direction) with a centre."""
    import ants

    tx = ants.read_transform(tx_file)
    p = np.asarray(tx.parameters, float)
    c = np.asarray(tx.fixed_parameters, float)
    A = p[:9].reshape(3, 3)
    t = p[9:12]
    M = np.eye(4)  # LPS: x_moving = A (x_fixed - c) + c + t
    M[:3, :3] = A
    M[:3, 3] = -A @ c + c + t
    flip = np.diag([-1.0, -1.0, 1.0, 1.0])  # RAS <-> LPS
    moving_from_fixed_ras = flip @ M @ flip
    return np.linalg.inv(moving_from_fixed_ras)


def store_ct(folder: Path, ct_path: Path, t1_path: Path) -> dict:
    """Register the CT, write its HU on the T1's grid into the subject folder and the summary."""
    import nibabel as nib

    from stimnav.planning.files.atomic_write import atomic_open

    t1_from_ct, hu_on_t1, summary = register_ct(ct_path, t1_path)
    t1 = nib.load(str(t1_path))
    out = Path(folder) / CT_FILE
    out.parent.mkdir(parents=True, exist_ok=True)
    img = nib.Nifti1Image(hu_on_t1, t1.affine)
    img.header.set_xyzt_units("mm")
    tmp = out.with_name(".ct_hu.part.nii.gz")
    nib.save(img, str(tmp))
    tmp.replace(out)
    meta = {"source": str(ct_path), "t1_from_ct": t1_from_ct.tolist(), "mapping": asdict(MAPPING),
            "mapping_reference": "Aubry et al. 2003, J Acoust Soc Am 113:84 (porosity from HU)", **summary}
    with atomic_open(Path(folder) / CT_META, "w") as f:
        json.dump(meta, f, indent=1)
    return meta


__all__ = ["CT_FILE", "CT_META", "CtError", "HuMapping", "MAPPING", "SubjectCt", "ct_key", "ct_medium", "register_ct",
           "store_ct", "subject_ct"]
