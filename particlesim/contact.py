"""Linear spring-dashpot contact formulas (LAMMPS granular, MercuryDPM conventions).

All in SI-consistent units: stiffness ``k`` in force/length, damping ``eta`` in
force/velocity, masses in mass units, times in time units.
"""
import math


def zeta_from_restitution(e):
    """Damping ratio ``zeta = -ln e / sqrt(pi^2 + ln^2 e)`` for restitution ``0 < e <= 1``."""
    if not (0.0 < e <= 1.0):
        raise ValueError(f"restitution must be in (0, 1], got {e}")
    le = math.log(e)
    return -le / math.sqrt(math.pi ** 2 + le * le)


def restitution_from_zeta(zeta):
    """``e = exp(-pi zeta / sqrt(1 - zeta^2))``; 0 for critically damped or overdamped contacts."""
    if zeta >= 1.0:
        return 0.0
    return math.exp(-math.pi * zeta / math.sqrt(1.0 - zeta * zeta))


def effective_mass(m_a, m_b):
    return m_a * m_b / (m_a + m_b)


def damping_from_restitution(e, k, m_eff):
    """``eta = 2 zeta sqrt(m_eff k)``."""
    return 2.0 * zeta_from_restitution(e) * math.sqrt(m_eff * k)


def contact_time(k, m_eff, eta=0.0):
    """Duration of a linear spring-dashpot contact, ``t_c = pi / sqrt(k/m_eff - (eta/(2 m_eff))^2)``.

    Returns ``inf`` for an overdamped contact (no oscillation: the pair never rebounds).
    """
    w2 = k / m_eff - (eta / (2.0 * m_eff)) ** 2
    if w2 <= 0:
        return math.inf
    return math.pi / math.sqrt(w2)


def undamped_period_limit(k, m_eff):
    """``t_c`` with no damping: the shortest contact time, used for stability checks."""
    return math.pi / math.sqrt(k / m_eff)
