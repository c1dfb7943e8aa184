use gbar::config::{Config, Origin};
use gbar::estimate::{Accumulator, Grid};
use gbar::likelihood::CurrentModel;
use gbar::simulate::Simulator;
use rayon::prelude::*;

fn main() {
    let path = std::env::args().nth(1).unwrap();
    let draws: u64 = std::env::args().nth(2).map_or(6, |s| s.parse().unwrap());
    let text = std::fs::read_to_string(&path).unwrap();
    let mut raw: gbar::config::RawConfig = toml::from_str(&text).unwrap();
    raw.physics.quantum_reflection = true;
    raw.estimator.adaptive = false;
    raw.estimator.multiple_reflection_map = std::env::var("MAP").is_ok();
    let config = Config::from_raw(raw, Origin::Inline).unwrap();
    if std::env::var("TIMING").is_ok() { timing(&config); return; }
    if let Ok(s) = std::env::var("CULPRIT") { culprits(&config, s.parse().unwrap()); return; }
    let sim = Simulator::from_config(&config);
    let (ev, _) = sim.simulate(1, 200_000);
    let mut cats = std::collections::BTreeMap::new();
    for e in ev.iter().filter(|e| e.event.surface.is_chamber()) {
        let k = (e.reflections.min(5), (e.reflections - e.wall_reflections).min(4));
        *cats.entry(k).or_insert(0usize) += 1;
    }
    eprintln!("categories (reflections≤5, plane bounces): {cats:?}");
    if std::env::var("CATS").is_ok() { return; }
    let cm = CurrentModel::from_config(&config);
    eprintln!("floor {:e}", cm.background_per_m2_s);
    let t_start = std::time::Instant::now();
    let res: Vec<String> = (0..draws).into_par_iter().map(|i| {
        let (events, _) = sim.simulate(100 + i, 1000);
        let mut out = String::new();
        for (name, keep) in [("all", 0), ("modelled", 1)].into_iter().take(if std::env::var("ONLYALL").is_ok() {1} else {2}) {
            let mut acc = Accumulator::new(cm.clone(), Grid::uniform(9.0, 10.6, 1601));
            let mut n = 0;
            for e in events.iter().filter(|e| match keep { 0 => true, 1 => e.has_modelled_path(), _ => e.reflections <= 1 }) {
                acc.add(&e.event);
                n += 1;
            }
            let est = acc.estimate().unwrap();
            out += &format!("{name}: n {n} pull {:+.2} std {:.4}  ", (est.g_mean_m_s2 - 9.81) / est.g_std_m_s2, est.g_std_m_s2);
        }
        format!("draw {i}: {out}")
    }).collect();
    for r in res { eprintln!("{r}"); }
    eprintln!("elapsed {:?}", t_start.elapsed());
}

#[allow(dead_code)]
pub fn culprits(config: &Config, seed: u64) {
    let sim = Simulator::from_config(config);
    let cm = CurrentModel::from_config(config);
    let (events, _) = sim.simulate(seed, 1000);
    let grid: Vec<f64> = (0..801).map(|k| 9.0 + 1.6 * k as f64 / 800.0).collect();
    let mut scratch = Vec::new();
    let mut total = vec![0.0; grid.len()];
    let mut per: Vec<(usize, Vec<f64>)> = Vec::new();
    for (i, e) in events.iter().enumerate() {
        if !e.event.surface.is_chamber() { continue; }
        let p = cm.prepare(&e.event);
        let mut out = vec![0.0; grid.len()];
        cm.log_current_on_grid(&p, &grid, &mut out, &mut scratch);
        for (t, o) in total.iter_mut().zip(&out) { *t += o; }
        per.push((i, out));
    }
    let kmax = (0..grid.len()).max_by(|&a, &b| total[a].partial_cmp(&total[b]).unwrap()).unwrap();
    let k0 = ((9.81f64 - 9.0) / 1.6 * 800.0).round() as usize;
    eprintln!("seed {seed}: max at g {:.4}, logL(max)-logL(g0) = {:.2}", grid[kmax], total[kmax] - total[k0]);
    let mut d: Vec<(f64, usize)> = per.iter().map(|(i, o)| (o[kmax] - o[k0], *i)).collect();
    d.sort_by(|a, b| b.0.partial_cmp(&a.0).unwrap());
    for (dl, i) in d.iter().take(6) {
        let e = &events[*i];
        eprintln!("  event {i}: dlogL {dl:.2} refl {} wall {} surface {:?} z {:.4} T {:.4} tof {:.4}", e.reflections, e.wall_reflections, e.event.surface, e.event.position_m.z, e.event.t_s, e.tof_s);
    }
}

#[allow(dead_code)]
pub fn timing(config: &Config) {
    let sim = Simulator::from_config(config);
    let cm = CurrentModel::from_config(config);
    let (events, _) = sim.simulate(100, 1000);
    let grid: Vec<f64> = (0..1601).map(|k| 9.0 + 1.6 * k as f64 / 1600.0).collect();
    let mut scratch = Vec::new();
    let mut bins = [(0usize, 0f64); 6];
    for e in events.iter().filter(|e| e.event.surface.is_chamber()) {
        let p = cm.prepare(&e.event);
        let mut out = vec![0.0; grid.len()];
        let t0 = std::time::Instant::now();
        cm.log_current_on_grid(&p, &grid, &mut out, &mut scratch);
        let dt = t0.elapsed().as_secs_f64();
        let b = match e.event.t_s { t if t < 0.2 => 0, t if t < 0.4 => 1, t if t < 0.8 => 2, t if t < 1.5 => 3, t if t < 3.0 => 4, _ => 5 };
        bins[b].0 += 1; bins[b].1 += dt;
    }
    for (b, (n, s)) in ["<0.2", "<0.4", "<0.8", "<1.5", "<3", ">3"].iter().zip(bins) { eprintln!("T {b}: {n} events, {s:.2} s, {:.1} ms each", 1e3 * s / n.max(1) as f64); }
}
