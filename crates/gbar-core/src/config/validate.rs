//! One validation per section of the file: each checks its values and builds the validated
//! section, or says which key of which file is wrong, what was found and what was expected.

use crate::constants::ELEMENTARY_CHARGE_C;
use crate::event::Surface;

use super::*;

pub(super) struct Validator<'a> {
    pub(super) origin: &'a Origin,
}

/// A physically meaningful acceleration: finite, |g| <= [`MAX_ABS_G_M_S2`].
fn physical(g: f64) -> bool {
    g.is_finite() && g.abs() <= MAX_ABS_G_M_S2
}

/// `[chamber]` and `[disks]`: positive sizes, disks inside the chamber, floor and ceiling
/// beyond the disks.
pub(super) fn validate_chamber_and_disks(
    v: &Validator<'_>,
    c: &RawChamber,
    d: &RawDisks,
) -> Result<(ChamberConfig, DisksConfig), ConfigError> {
    v.check(
        "chamber.radius_m",
        c.radius_m,
        c.radius_m.is_finite() && c.radius_m > 0.0,
        "expected a finite radius > 0",
    )?;

    v.check(
        "disks.radius_m",
        d.radius_m,
        d.radius_m.is_finite() && d.radius_m >= 0.0,
        "expected a finite radius >= 0 (0 = no disks)",
    )?;
    v.check(
        "disks.radius_m",
        d.radius_m,
        d.radius_m < c.radius_m,
        &format!(
            "the disks must be narrower than the chamber (chamber.radius_m = {})",
            c.radius_m
        ),
    )?;
    v.check(
        "disks.height_m",
        d.height_m,
        d.height_m.is_finite() && d.height_m >= 0.0,
        "expected a finite height >= 0",
    )?;
    if d.radius_m > 0.0 {
        v.check(
            "disks.height_m",
            d.height_m,
            d.height_m > 0.0,
            "disks of non-zero radius need a height > 0 (the source sits between them)",
        )?;
    }
    let disk_h = if d.radius_m > 0.0 { d.height_m } else { 0.0 };
    if let Some(f) = c.floor_z_m {
        v.check(
            "chamber.floor_z_m",
            f,
            f.is_finite() && f < 0.0,
            "the floor must lie below the source (z < 0)",
        )?;
        v.check(
            "chamber.floor_z_m",
            f,
            f < -disk_h,
            &format!("the floor must lie below the lower disk (z < -{disk_h})"),
        )?;
    }
    if let Some(cz) = c.ceiling_z_m {
        v.check(
            "chamber.ceiling_z_m",
            cz,
            cz.is_finite() && cz > 0.0,
            "the ceiling must lie above the source (z > 0)",
        )?;
        v.check(
            "chamber.ceiling_z_m",
            cz,
            cz > disk_h,
            &format!("the ceiling must lie above the upper disk (z > {disk_h})"),
        )?;
    }

    Ok((
        ChamberConfig {
            radius_m: c.radius_m,
            floor_z_m: c.floor_z_m,
            ceiling_z_m: c.ceiling_z_m,
        },
        DisksConfig {
            radius_m: d.radius_m,
            height_m: d.height_m,
        },
    ))
}

/// `[source]`: one trap frequency or three, the excess energy, the photodetachment τ.
pub(super) fn validate_source(v: &Validator<'_>, s: &RawSource) -> Result<SourceConfig, ConfigError> {
    let freqs = match (s.trap_frequency_hz, s.trap_frequencies_hz) {
        (Some(_), Some(_)) => {
            return Err(v.invalid(
                "source.trap_frequencies_hz",
                "given",
                "give either source.trap_frequency_hz or source.trap_frequencies_hz, not both",
            ));
        }
        (None, None) => {
            return Err(v.invalid(
                "source.trap_frequency_hz",
                "missing",
                "expected the trap frequency in Hz (or trap_frequencies_hz = [fx, fy, fz])",
            ));
        }
        (Some(f), None) => {
            v.check(
                "source.trap_frequency_hz",
                f,
                f.is_finite() && f > 0.0,
                "expected a finite frequency > 0",
            )?;
            [f; 3]
        }
        (None, Some(fs)) => {
            for f in fs {
                v.check(
                    "source.trap_frequencies_hz",
                    f,
                    f.is_finite() && f > 0.0,
                    "expected three finite frequencies > 0",
                )?;
            }
            fs
        }
    };
    v.check(
        "source.excess_energy_ueV",
        s.excess_energy_uev,
        s.excess_energy_uev.is_finite() && s.excess_energy_uev >= 0.0,
        "expected a finite energy >= 0",
    )?;
    v.check(
        "source.tau_s",
        s.tau_s,
        s.tau_s.is_finite() && s.tau_s >= 0.0,
        "expected a finite time scale >= 0",
    )?;

    let offset_m = s.offset_m.unwrap_or([0.0; 3]);
    for x in offset_m {
        v.check(
            "source.offset_m",
            x,
            x.is_finite(),
            "expected three finite coordinates (x, y, z) in m",
        )?;
    }
    let tilt = s.polarisation_tilt_deg.unwrap_or(0.0);
    v.check(
        "source.polarisation_tilt_deg",
        tilt,
        tilt.is_finite() && tilt.abs() <= 90.0,
        "expected a finite angle within ±90 degrees",
    )?;
    Ok(SourceConfig {
        trap_frequencies_hz: freqs,
        excess_energy_j: s.excess_energy_uev * 1e-6 * ELEMENTARY_CHARGE_C,
        polarisation: s.polarisation,
        tau_s: s.tau_s,
        offset_m,
        polarisation_tilt_deg: tilt,
    })
}

/// The source's offset: inside the chamber, and between the disks (the atoms start there).
pub(super) fn validate_source_position(
    v: &Validator<'_>,
    s: &SourceConfig,
    chamber: &ChamberConfig,
    disks: &DisksConfig,
) -> Result<(), ConfigError> {
    let [x, y, z] = s.offset_m();
    let shown = format!("[{x}, {y}, {z}]");
    v.check(
        "source.offset_m",
        &shown,
        x.hypot(y) < chamber.radius_m(),
        "the source must lie inside the chamber (sqrt(x² + y²) < chamber.radius_m)",
    )?;
    if disks.radius_m() > 0.0 {
        v.check(
            "source.offset_m",
            &shown,
            z.abs() < disks.height_m(),
            &format!(
                "the source must lie between the disks (|z| < disks.height_m = {})",
                disks.height_m()
            ),
        )?;
    }
    v.check(
        "source.offset_m",
        &shown,
        chamber.floor_z_m().is_none_or(|f| z > f) && chamber.ceiling_z_m().is_none_or(|c| z < c),
        "the source must lie between the floor and the ceiling",
    )
}

/// `[physics]`: g and the quantum-reflection scattering length.
pub(super) fn validate_physics(v: &Validator<'_>, p: &RawPhysics) -> Result<PhysicsConfig, ConfigError> {
    v.check(
        "physics.g_m_s2",
        p.g_m_s2,
        physical(p.g_m_s2),
        &format!("expected a finite acceleration (any sign) with |g| <= {MAX_ABS_G_M_S2} m/s²"),
    )?;
    v.check(
        "physics.qr_scattering_length_m",
        p.qr_scattering_length_m,
        p.qr_scattering_length_m.is_finite() && p.qr_scattering_length_m > 0.0,
        "expected a finite length > 0",
    )?;

    Ok(PhysicsConfig {
        g_m_s2: p.g_m_s2,
        quantum_reflection: p.quantum_reflection,
        max_reflections: p.max_reflections,
        qr_scattering_length_m: p.qr_scattering_length_m,
    })
}

/// `[detector]`: resolutions finite and >= 0, the position resolution below a tenth of the
/// chamber's radius, the time resolution at most 1 s.
pub(super) fn validate_detector(
    v: &Validator<'_>,
    d: &RawDetector,
    c: &ChamberConfig,
) -> Result<DetectorConfig, ConfigError> {
    let r = c.radius_m();
    v.check(
        "detector.position_resolution_m",
        d.position_resolution_m,
        d.position_resolution_m.is_finite() && d.position_resolution_m >= 0.0 && d.position_resolution_m < 0.1 * r,
        &format!("expected a finite length >= 0 and below a tenth of chamber.radius_m = {r}"),
    )?;
    v.check(
        "detector.time_resolution_s",
        d.time_resolution_s,
        d.time_resolution_s.is_finite() && d.time_resolution_s >= 0.0 && d.time_resolution_s <= 1.0,
        "expected a finite time >= 0 and at most 1 s",
    )?;
    let keys = [
        ("detector.efficiency_wall", d.efficiency_wall, true, "the wall"),
        (
            "detector.efficiency_floor",
            d.efficiency_floor,
            c.floor_z_m().is_some(),
            "a floor",
        ),
        (
            "detector.efficiency_ceiling",
            d.efficiency_ceiling,
            c.ceiling_z_m().is_some(),
            "a ceiling",
        ),
    ];
    for (key, eff, exists, what) in keys {
        v.check(
            key,
            eff,
            (0.0..=1.0).contains(&eff),
            "expected a probability from 0 to 1",
        )?;
        v.check(
            key,
            eff,
            exists || eff == 1.0,
            &format!(
                "the chamber has no {} (chamber.{}_z_m): remove the key",
                &what[2..],
                &what[2..]
            ),
        )?;
    }
    v.check(
        "detector.efficiency_disks",
        d.efficiency_disks,
        (0.0..=1.0).contains(&d.efficiency_disks),
        "expected a probability from 0 to 1",
    )?;
    v.check(
        "detector.efficiency_wall",
        d.efficiency_wall,
        keys.iter().any(|&(_, eff, exists, _)| exists && eff > 0.0),
        "the detector must see some of the chamber: an efficiency above 0 on the wall, the floor or the ceiling",
    )?;
    let mut efficiency = [1.0; 5];
    for (s, eff) in [
        (Surface::Wall, d.efficiency_wall),
        (Surface::Floor, d.efficiency_floor),
        (Surface::Ceiling, d.efficiency_ceiling),
        (Surface::DiskUpper, d.efficiency_disks),
        (Surface::DiskLower, d.efficiency_disks),
    ] {
        efficiency[s.code() as usize] = eff;
    }
    Ok(DetectorConfig {
        position_resolution_m: d.position_resolution_m,
        time_resolution_s: d.time_resolution_s,
        efficiency,
    })
}

/// `[estimator]`: the grid (range, points, resolution, adaptive limits), the densities, and the
/// disk-count term (which needs disks and no quantum reflection: `p`, `d` are validated).
pub(super) fn validate_estimator(
    v: &Validator<'_>,
    e: &RawEstimator,
    p: &PhysicsConfig,
    d: &DisksConfig,
) -> Result<EstimatorConfig, ConfigError> {
    v.check(
        "estimator.g_min_m_s2",
        e.g_min_m_s2,
        physical(e.g_min_m_s2),
        &format!("expected a finite acceleration with |g| <= {MAX_ABS_G_M_S2} m/s²"),
    )?;
    v.check(
        "estimator.g_max_m_s2",
        e.g_max_m_s2,
        physical(e.g_max_m_s2) && e.g_max_m_s2 > e.g_min_m_s2,
        &format!(
            "expected a finite value > estimator.g_min_m_s2 = {} with |g| <= {MAX_ABS_G_M_S2} m/s²",
            e.g_min_m_s2
        ),
    )?;
    v.check(
        "estimator.grid_points",
        e.grid_points,
        (2..=MAX_GRID_POINTS).contains(&e.grid_points),
        &format!("expected 2 to {MAX_GRID_POINTS} grid points (the Likelihood message carries every point)"),
    )?;
    if e.adaptive {
        v.check(
            "estimator.grid_points",
            e.grid_points,
            e.grid_points >= MIN_ADAPTIVE_GRID_POINTS,
            &format!(
                "expected at least {MIN_ADAPTIVE_GRID_POINTS} points for the adaptive grid, which narrows to about ±9 σ of the posterior (fewer leave the posterior unresolved, and its intervals wrong); or adaptive = false for a coarse fixed grid"
            ),
        )?;
    }
    let g_limits_m_s2 = match e.g_limits_m_s2.as_deref() {
        None => default_g_limits(e.g_min_m_s2, e.g_max_m_s2),
        Some(&[lo, hi]) => {
            v.check(
                "estimator.g_limits_m_s2",
                format!("[{lo}, {hi}]"),
                physical(lo) && physical(hi) && lo <= e.g_min_m_s2 && hi >= e.g_max_m_s2,
                &format!(
                    "expected [low, high] with |g| <= {MAX_ABS_G_M_S2} m/s² holding the grid [g_min_m_s2, g_max_m_s2] = [{}, {}]",
                    e.g_min_m_s2, e.g_max_m_s2
                ),
            )?;
            (lo, hi)
        }
        Some(other) => {
            return Err(v.invalid(
                "estimator.g_limits_m_s2",
                format!("{other:?}"),
                "expected two numbers, [low, high]",
            ));
        }
    };
    // Neighbouring grid points must be distinct numbers: the step at least a few units in
    // the last place of the largest |g| of the grid.
    let step = (e.g_max_m_s2 - e.g_min_m_s2) / f64::from(e.grid_points - 1);
    let largest = e.g_min_m_s2.abs().max(e.g_max_m_s2.abs()).max(1.0);
    v.check(
        "estimator.grid_points",
        e.grid_points,
        step.is_finite() && step >= 4.0 * f64::EPSILON * largest,
        &format!(
            "the grid step (g_max_m_s2 - g_min_m_s2) / (grid_points - 1) = {step:e} m/s² is below the floating-point resolution at {largest} m/s²: fewer points or a wider range"
        ),
    )?;
    v.check(
        "estimator.background_per_m2_s",
        e.background_per_m2_s,
        e.background_per_m2_s.is_finite() && e.background_per_m2_s >= 0.0,
        "expected a finite density >= 0",
    )?;
    if let Some(f) = e.multiple_reflection_density_per_m2_s {
        v.check(
            "estimator.multiple_reflection_density_per_m2_s",
            f,
            f.is_finite() && f >= 0.0,
            "expected a finite density >= 0",
        )?;
    }
    if e.disk_count_term {
        v.check(
            "estimator.disk_count_term",
            "true",
            !p.quantum_reflection,
            "the disk-count term is modelled without quantum reflection only (set physics.quantum_reflection = false)",
        )?;
        v.check(
            "estimator.disk_count_term",
            "true",
            d.radius_m > 0.0,
            "the disk-count term needs disks (disks.radius_m > 0)",
        )?;
    }

    Ok(EstimatorConfig {
        g_min_m_s2: e.g_min_m_s2,
        g_max_m_s2: e.g_max_m_s2,
        grid_points: e.grid_points,
        mode: e.mode,
        background_per_m2_s: e.background_per_m2_s,
        adaptive: e.adaptive,
        g_limits_m_s2,
        multiple_reflection_density_per_m2_s: e.multiple_reflection_density_per_m2_s,
        multiple_reflection_map: e.multiple_reflection_map,
        disk_count_term: e.disk_count_term,
        nuisance: [None; MAX_NUISANCE_PARAMETERS],
    })
}

/// `[estimator] nuisance`: at most [`MAX_NUISANCE_PARAMETERS`] distinct parameters of the table
/// ([`parameters::PARAMETERS`]) that the configuration has, each with σ > 0 and an odd number of
/// nodes, every node a valid configuration; not with quantum reflection or the disk-count term
/// (the normalisation of the likelihood in θ, P_c(g, θ), is computed without them).
pub(super) fn validate_nuisance(v: &Validator<'_>, raw: &RawConfig) -> Result<Vec<NuisanceConfig>, ConfigError> {
    const KEY: &str = "estimator.nuisance";
    let list = &raw.estimator.nuisance;
    if list.is_empty() {
        return Ok(Vec::new());
    }
    let keys: Vec<&str> = list.iter().map(|n| n.key.as_str()).collect();
    v.check(
        KEY,
        format!("{keys:?}"),
        list.len() <= MAX_NUISANCE_PARAMETERS,
        &format!(
            "expected at most {MAX_NUISANCE_PARAMETERS} parameters (the likelihood is kept on every node of their product)"
        ),
    )?;
    v.check(
        KEY,
        format!("{keys:?}"),
        !raw.physics.quantum_reflection,
        "nuisance parameters are marginalised without quantum reflection only (the probability that an atom \
         reaches the chamber, which normalises the likelihood in θ, is not yet computed with reflections)",
    )?;
    v.check(
        KEY,
        format!("{keys:?}"),
        !raw.estimator.disk_count_term,
        "not with estimator.disk_count_term (the marginal likelihood is that of the chamber's events given their number)",
    )?;
    let mut out = Vec::with_capacity(list.len());
    for (i, n) in list.iter().enumerate() {
        let Some(parameter) = parameters::parameter(&n.key) else {
            let known: Vec<&str> = parameters::PARAMETERS.iter().map(|p| p.key).collect();
            return Err(v.invalid(KEY, &n.key, &format!("expected one of {}", known.join(", "))));
        };
        v.check(
            KEY,
            &n.key,
            !parameter.simulated_only,
            "the likelihood does not model this parameter (it takes the source at the origin and the polarisation \
             along its axis): it is varied in simulations only (gbar study systematics), not marginalised",
        )?;
        let Some(mean) = parameter.value(raw) else {
            return Err(v.invalid(
                KEY,
                &n.key,
                "the configuration does not have this parameter (no floor, ceiling or disks; a per-axis trap; no \
                 time resolution; an efficiency of 1, which cannot be exceeded)",
            ));
        };
        v.check(
            KEY,
            &n.key,
            !keys[..i].contains(&n.key.as_str()),
            "each parameter may be named once",
        )?;
        v.check(
            KEY,
            format!("{} sigma = {}", n.key, n.sigma),
            n.sigma.is_finite() && n.sigma > 0.0,
            &format!(
                "expected the prior's standard deviation, finite and > 0, in {}",
                parameter.unit
            ),
        )?;
        let points = n.points.unwrap_or(if list.len() == 1 {
            DEFAULT_NUISANCE_POINTS
        } else {
            DEFAULT_NUISANCE_POINTS_OF_TWO
        });
        v.check(
            KEY,
            format!("{} points = {points}", n.key),
            (MIN_NUISANCE_POINTS..=MAX_NUISANCE_POINTS).contains(&points) && points % 2 == 1,
            &format!(
                "expected an odd number of nodes, {MIN_NUISANCE_POINTS} to {MAX_NUISANCE_POINTS} (odd: the configured value is one)"
            ),
        )?;
        // The nodes must be distinct numbers: their spacing a few units in the last place of θ.
        let spacing = 2.0 * NUISANCE_SPAN_SIGMAS * n.sigma / f64::from(points - 1);
        v.check(
            KEY,
            format!("{} sigma = {:e}", n.key, n.sigma),
            spacing >= 1e3 * f64::EPSILON * mean.abs(),
            &format!(
                "the prior is narrower than the floating-point resolution of {} = {mean} (the nodes would coincide): fix the parameter instead (no nuisance entry)",
                n.key
            ),
        )?;
        let c = NuisanceConfig {
            parameter,
            mean,
            sigma: n.sigma,
            points,
        };
        // The nodes' configurations, without the nuisance entries (a node is a fixed model).
        for (x, _) in [c.nodes()[0], c.nodes()[points as usize - 1]] {
            let mut node = raw.clone();
            node.estimator.nuisance.clear();
            parameter.set_value(&mut node, x);
            if let Err(e) = Config::from_raw(node, Origin::Inline) {
                let why = match e {
                    ConfigError::Invalid {
                        key, value, expected, ..
                    } => format!("{key} = {value}: {expected}"),
                    other => other.to_string(),
                };
                return Err(v.invalid(
                    KEY,
                    format!("{} sigma = {}", n.key, n.sigma),
                    &format!(
                        "the nodes span ±{NUISANCE_SPAN_SIGMAS} σ, and the node {} = {x} is not a valid configuration ({why}): a smaller sigma",
                        n.key
                    ),
                ));
            }
        }
        out.push(c);
    }
    Ok(out)
}

/// `[transport]`: the iceoryx2 prefix, the ROS 2 domain, the DDS interface addresses.
pub(super) fn validate_transport(v: &Validator<'_>, t: &RawTransport) -> Result<TransportConfig, ConfigError> {
    v.check(
        "transport.iox2_prefix",
        &t.iox2_prefix,
        !t.iox2_prefix.is_empty()
            && t.iox2_prefix.len() <= 64
            && t.iox2_prefix
                .bytes()
                .all(|b| b.is_ascii_alphanumeric() || b"_-.".contains(&b)),
        "expected 1 to 64 characters among A-Z a-z 0-9 _ - . (it starts file names)",
    )?;
    if let Some(id) = t.ros_domain_id {
        v.check(
            "transport.ros_domain_id",
            id,
            id <= MAX_ROS_DOMAIN_ID,
            &format!("expected a domain id 0..={MAX_ROS_DOMAIN_ID} (the RTPS port formula)"),
        )?;
    }
    let mut dds_interfaces = Vec::with_capacity(t.dds_interfaces.len());
    for a in &t.dds_interfaces {
        match a.parse::<std::net::IpAddr>() {
            // An address named twice is one interface (two would make RustDDS bind 0.0.0.0).
            Ok(ip) if dds_interfaces.contains(&ip) => {}
            Ok(std::net::IpAddr::V4(ip)) if !(ip.is_unspecified() || ip.is_multicast() || ip.is_broadcast()) => {
                dds_interfaces.push(std::net::IpAddr::V4(ip))
            }
            Ok(ip) => {
                return Err(v.invalid(
                    "transport.dds_interfaces",
                    ip,
                    "expected the IPv4 address of a local interface, e.g. \"127.0.0.1\" (not 0.0.0.0, a multicast or broadcast address, or IPv6, which gbar's DDS set-up does not use)",
                ));
            }
            Err(_) => {
                return Err(v.invalid(
                    "transport.dds_interfaces",
                    a,
                    "expected IP addresses of local interfaces, e.g. [\"127.0.0.1\"]",
                ));
            }
        }
    }
    v.check(
        "transport.dds_interfaces",
        "[]",
        !dds_interfaces.is_empty(),
        "expected at least one interface address (\"127.0.0.1\" for this machine only)",
    )?;

    Ok(TransportConfig {
        iox2_prefix: t.iox2_prefix.clone(),
        ros_domain_id: t.ros_domain_id,
        dds_interfaces,
    })
}

impl Validator<'_> {
    /// The refusal of `key` = `value`: a long number is shown in exponent form (1e300, not
    /// 301 digits), other values cut to [`crate::text::EXCERPT_CHARS`] characters.
    fn invalid(&self, key: &'static str, value: impl fmt::Display, expected: &str) -> ConfigError {
        let value = value.to_string();
        let value = match value.parse::<f64>() {
            Ok(x) if value.len() > 24 => format!("{x:e}"),
            _ => crate::text::excerpt(&value).into_owned(),
        };
        ConfigError::Invalid {
            origin: self.origin.clone(),
            key,
            value,
            expected: expected.to_string(),
        }
    }

    pub(super) fn check(
        &self,
        key: &'static str,
        value: impl fmt::Display,
        ok: bool,
        expected: &str,
    ) -> Result<(), ConfigError> {
        if ok {
            Ok(())
        } else {
            Err(self.invalid(key, value, expected))
        }
    }
}
