//! `gbar monitor`: the shift crew's dashboard (ratatui), fed by the estimator's estimate and
//! likelihood streams over iceoryx2 or ROS 2. What it shows is computed by
//! [`gbar::live::monitor::MonitorState`]; this file only reads the transport and draws.
//!
//! Without a terminal (or with `--plain`) it prints instead a status line (run state, estimate,
//! intervals, rate) when something changed, at most one per second, and exits once the estimator
//! is gone, so a launch file with a monitor also runs unattended.

use std::io::{IsTerminal, Write};
use std::path::PathBuf;
use std::time::{Duration, Instant};

use ratatui::Frame;
use ratatui::crossterm::event::{self, Event, KeyCode, KeyEventKind, KeyModifiers};
use ratatui::layout::{Constraint, Direction, Layout, Rect};
use ratatui::style::{Color, Modifier, Style};
use ratatui::symbols::Marker;
use ratatui::text::{Line, Span};
use ratatui::widgets::{Axis, Block, Chart, Dataset, GraphType, LegendPosition, Paragraph};

use gbar::constants::G0_M_S2;
use gbar::live::monitor::{Expectation, MonitorState, Status};
use gbar::msg::GravityEstimate;
use gbar::transport::Transport;

use super::Failure;
use super::nodes::{TransportArgs, estimate_reader};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Transport to read the estimator's output from.
    #[arg(long, default_value = "iox2")]
    input: Transport,
    /// The run's configuration: its [transport], and the Cramér–Rao expectation drawn with the
    /// history (Fisher information by Monte Carlo, about a second, computed in the background).
    #[arg(long)]
    config: Option<PathBuf>,
    /// One status line per second on standard output instead of the dashboard (the default
    /// when standard output is not a terminal); exits once the estimator is gone.
    #[arg(long)]
    plain: bool,
    #[command(flatten)]
    transport_args: TransportArgs,
}

/// How often the dashboard is redrawn, and the transport asked whether the estimator is there.
const REDRAW: Duration = Duration::from_millis(250);
const PRESENCE_EVERY: Duration = Duration::from_secs(1);

pub fn run(a: Args) -> Result<(), Failure> {
    let node = "gbar_monitor"; // the name in the code; `-r __node:=` renames it
    let mut config = a.transport_args.transport_config(a.config.as_deref(), node)?;
    if a.config.is_some() {
        // The Cramér–Rao expectation is the perfect detector's.
        config = super::analysable(config)?;
    }
    let source = match a.input {
        Transport::Iox2 => format!("iceoryx2, prefix {}", config.transport().iox2_prefix()),
        Transport::Ros2 => format!(
            "ROS 2, domain {}",
            gbar::transport::ros2::domain_id(&config).map_err(anyhow::Error::new)?
        ),
    };
    // The Cramér–Rao expectation, computed while the monitor already shows the estimate.
    let nuisance = config.estimator().nuisance();
    let configured_nuisance = (a.config.is_some() && !nuisance.is_empty())
        .then(|| (nuisance.len() as u8, gbar::nuisance::describe(&nuisance)));
    let mut crb = a.config.as_ref().map(|_| {
        let config = config.clone();
        std::thread::spawn(move || Expectation::of(&config))
    });
    let mut reader = estimate_reader(&config, a.input, node)?;
    let stop = super::interrupt_flag();
    let plain = a.plain || !owns_a_terminal();
    let mut state = MonitorState::new();
    let mut terminal = if plain { None } else { Some(TerminalGuard::new()?) };
    let mut last_presence: Option<Instant> = None;
    let mut last_draw: Option<Instant> = None;
    let mut last_key = None;
    while !stop.load(std::sync::atomic::Ordering::Relaxed) {
        let estimates = reader.estimates(Duration::from_millis(50))?;
        let likelihoods = reader.likelihoods()?;
        let now = wall_s();
        for l in likelihoods {
            state.on_likelihood(l);
        }
        for e in &estimates {
            state.on_estimate(e, now);
        }
        if last_presence.is_none_or(|t| t.elapsed() >= PRESENCE_EVERY) {
            state.set_publishers(reader.publishers());
            last_presence = Some(Instant::now());
        }
        if crb.as_ref().is_some_and(|h| h.is_finished()) {
            state.expectation = crb.take().and_then(|h| h.join().ok());
        }
        let view = View {
            state: &state,
            now_s: now,
            source: &source,
            computing_crb: crb.is_some(),
            has_config: a.config.is_some(),
            configured_nuisance: configured_nuisance.as_ref(),
        };
        match &mut terminal {
            Some(t) => {
                let mut quit = t.hung_up();
                let mut resized = false;
                while let Ok(e) = t.events.try_recv() {
                    match e {
                        Event::Key(k) if k.kind == KeyEventKind::Press => {
                            quit |= matches!(k.code, KeyCode::Char('q') | KeyCode::Char('Q') | KeyCode::Esc)
                                || (k.code == KeyCode::Char('c') && k.modifiers.contains(KeyModifiers::CONTROL));
                        }
                        Event::Resize(_, _) => resized = true,
                        _ => {}
                    }
                }
                if quit {
                    break;
                }
                if resized || !estimates.is_empty() || last_draw.is_none_or(|d| d.elapsed() >= REDRAW) {
                    t.terminal.draw(|f| draw(f, &view))?;
                    last_draw = Some(Instant::now());
                }
            }
            None => {
                // A line per second at most, when the status or the estimate changed; the
                // last line when the estimator is gone.
                let status = state.status(now);
                let gone = status == Status::Gone;
                let key = (std::mem::discriminant(&status), state.n_messages);
                if (gone || last_draw.is_none_or(|d| d.elapsed() >= Duration::from_secs(1))) && last_key != Some(key) {
                    let mut out = std::io::stdout().lock();
                    writeln!(out, "{}", plain_line(&view))?;
                    out.flush()?;
                    last_key = Some(key);
                    last_draw = Some(Instant::now());
                }
                if gone {
                    break;
                }
            }
        }
    }
    drop(terminal);
    if let Some(e) = state.latest() {
        // The line a shift copies into the logbook: the state of the run, the interval and its
        // caveats, as the dashboard showed them. The terminal may be gone: do not panic on a
        // failed write.
        let view = View {
            state: &state,
            now_s: wall_s(),
            source: &source,
            computing_crb: false,
            has_config: a.config.is_some(),
            configured_nuisance: configured_nuisance.as_ref(),
        };
        let interval = if e.g_mean_m_s2.is_finite() {
            format!(
                " · 68 % [{:.4}, {:.4}] m/s²{}",
                e.ci68_low_m_s2,
                e.ci68_high_m_s2,
                nuisance_text(&view, e)
            )
        } else {
            String::new()
        };
        let _ = writeln!(
            std::io::stderr(),
            "gbar monitor: last estimate: {} · {}{interval}",
            summary(e),
            run_state_text(e)
        );
    }
    Ok(())
}

/// Raw mode and the alternate screen while the dashboard runs; the terminal is restored when
/// this is dropped, whatever the exit path (ratatui also restores it on a panic).
///
/// Keys and resizes are read by a thread of their own: crossterm's reader spins without end on
/// a terminal that has hung up (end of file on standard input), and must not take the main loop
/// with it; the main loop notices the hang-up itself ([`Self::hung_up`]) or gets SIGHUP.
struct TerminalGuard {
    terminal: ratatui::DefaultTerminal,
    events: std::sync::mpsc::Receiver<Event>,
}

impl TerminalGuard {
    fn new() -> std::io::Result<Self> {
        let terminal = ratatui::try_init()?;
        let (tx, events) = std::sync::mpsc::channel();
        std::thread::Builder::new()
            .name("gbar-monitor-keys".into())
            .spawn(move || {
                while let Ok(e) = event::read() {
                    if tx.send(e).is_err() {
                        break;
                    }
                }
            })?;
        Ok(TerminalGuard { terminal, events })
    }

    /// Whether the terminal has gone (its window closed, the ssh connection dropped).
    fn hung_up(&self) -> bool {
        let mut fd = libc::pollfd {
            fd: libc::STDIN_FILENO,
            events: libc::POLLIN,
            revents: 0,
        };
        let n = unsafe { libc::poll(&mut fd, 1, 0) };
        n > 0 && fd.revents & (libc::POLLHUP | libc::POLLERR | libc::POLLNVAL) != 0
    }
}

impl Drop for TerminalGuard {
    fn drop(&mut self) {
        if !self.hung_up() {
            let _ = self.terminal.show_cursor();
            ratatui::restore();
        }
    }
}

/// Whether this process has a terminal of its own for the dashboard: standard input and output
/// are the same terminal (the keys that quit it and the screen it draws on) and this process is
/// in that terminal's foreground. Under ROS 2's launch with `emulate_tty: true`, standard output
/// is a pty of the launch's while standard input is the user's terminal, or nothing; started in
/// the background (`&`), the terminal belongs to the shell. The monitor then prints lines.
fn owns_a_terminal() -> bool {
    use std::os::fd::AsRawFd;
    if !std::io::stdin().is_terminal() || !std::io::stdout().is_terminal() {
        return false;
    }
    let device = |fd: i32| {
        let mut st: libc::stat = unsafe { std::mem::zeroed() };
        (unsafe { libc::fstat(fd, &mut st) } == 0).then_some(st.st_rdev)
    };
    let (input, output) = (std::io::stdin().as_raw_fd(), std::io::stdout().as_raw_fd());
    // A terminal of no size (`script` with nothing behind it, some CI runners) shows nothing.
    let mut size: libc::winsize = unsafe { std::mem::zeroed() };
    let sized = unsafe { libc::ioctl(output, libc::TIOCGWINSZ, &mut size) } == 0 && size.ws_col > 0 && size.ws_row > 0;
    sized
        && device(input).is_some()
        && device(input) == device(output)
        && unsafe { libc::tcgetpgrp(input) == libc::getpgrp() }
}

fn wall_s() -> f64 {
    gbar::msg::now_ns() as f64 * 1e-9
}

/// What one frame shows.
struct View<'a> {
    state: &'a MonitorState,
    now_s: f64,
    source: &'a str,
    computing_crb: bool,
    has_config: bool,
    /// With a `--config` that marginalises nuisance parameters: how many, and which (to name
    /// them when the estimate says it is marginalised over as many).
    configured_nuisance: Option<&'a (u8, String)>,
}

/// What the intervals' line adds when the estimate is marginalised over nuisance parameters
/// (its `nuisance_*` fields): over how many, how much wider than with them fixed, and a warning
/// when a parameter's posterior is cut at its prior's limit or lies on too few nodes. Empty for
/// an estimate with every parameter fixed, whatever `--config` says: the estimate is the
/// estimator's. The message does not say which parameters the estimator marginalises: the
/// monitor's `--config` may name others, so its entries are shown as its own (when as many).
fn nuisance_text(v: &View, e: &GravityEstimate) -> String {
    let n = e.nuisance_count;
    if n == 0 {
        return String::new();
    }
    let counted = if n == 1 {
        "1 nuisance parameter".to_string()
    } else {
        format!("{n} nuisance parameters")
    };
    let over = match v.configured_nuisance {
        Some((k, described)) if *k == n => format!("{counted} (in --config: {described})"),
        Some(_) => format!("{counted} (not those of --config)"),
        None => counted,
    };
    let r = e.nuisance_ci68_width_ratio;
    let wider = if r.is_finite() {
        format!(": {r:.2} × the width with {} fixed", if n == 1 { "it" } else { "them" })
    } else {
        String::new()
    };
    let mut warning = String::new();
    if e.nuisance_at_prior_limit {
        warning += " · WARNING: a nuisance parameter's posterior is cut at its prior's limit: do not use the interval";
    }
    if e.nuisance_coarse {
        // A note, not a warning: 37 of 200 such draws (docs/paper-nuisance, σ 2 mm) covered
        // 0.62 ± 0.08, consistent with 68 %.
        warning += " · note: the nuisance parameters' posterior lies on too few nodes (configure more points)";
    }
    format!(" (marginalised over {over}{wider}){warning}")
}

fn status_text(v: &View) -> (String, Color) {
    let s = v.state;
    match s.status(v.now_s) {
        Status::Waiting => (
            "WAITING: no estimator publishes yet (start `gbar estimator`)".into(),
            Color::Yellow,
        ),
        Status::Live => ("LIVE".into(), Color::Green),
        Status::Silent { for_s } => (
            match s.publishers() {
                Some(_) => format!("SILENT: no estimate for {for_s:.0} s (the estimator is there; no new event)"),
                None => format!("SILENT: no estimate for {for_s:.0} s"),
            },
            Color::Yellow,
        ),
        Status::Gone => (
            "GONE: the estimator has stopped; its last state is shown".into(),
            Color::Red,
        ),
    }
}

fn summary(e: &GravityEstimate) -> String {
    format!(
        "run {} · {} · ǧ = {:.4} ± {:.4} m/s² ({:.5} ± {:.5} × 9.81)",
        e.run_id,
        counts(e),
        e.g_mean_m_s2,
        e.g_std_m_s2,
        e.g_mean_m_s2 / G0_M_S2,
        e.g_std_m_s2 / G0_M_S2
    )
}

fn counts(e: &GravityEstimate) -> String {
    format!(
        "received {} · used {} · rejected {} · duplicate {} · conflicting {} · missing {}",
        e.n_received, e.n_used, e.n_rejected, e.n_duplicate, e.n_conflicting, e.n_missing
    )
}

/// The run's state (complete, k missing, conflict, open, no estimate) and the grid flag, in
/// the colour it deserves: what a number on the monitor can be trusted for.
fn run_state_line(e: &GravityEstimate) -> Line<'static> {
    use gbar::msg::RunState;
    let state = e.state();
    let colour = match state {
        RunState::Complete { .. } => Color::Green,
        RunState::Open { n_missing: 0 } => Color::Cyan,
        RunState::Open { .. } | RunState::NoEstimate => Color::Yellow,
        RunState::Conflict { .. } | RunState::Incomplete { .. } => Color::Red,
    };
    let mut spans = vec![Span::styled(
        state.label(),
        Style::default().fg(colour).add_modifier(Modifier::BOLD),
    )];
    if e.truncated {
        spans.push(Span::styled(
            "  ·  TRUNCATED: the grid cuts the likelihood, the intervals are cut",
            Style::default().fg(Color::Red).add_modifier(Modifier::BOLD),
        ));
    }
    Line::from(spans)
}

fn run_state_text(e: &GravityEstimate) -> String {
    let mut t = e.state().label();
    if e.truncated {
        t += " · TRUNCATED: the grid cuts the likelihood";
    }
    t
}

fn rate_text(v: &View) -> String {
    let rate = v
        .state
        .event_rate_hz(v.now_s)
        .map_or("rate –".to_string(), |r| format!("{r:.1} events/s"));
    let last = v
        .state
        .since_last_event_s(v.now_s)
        .map_or("no event yet".to_string(), |s| {
            format!("last event {} ago", duration(s))
        });
    format!("{rate} · {last}")
}

fn duration(s: f64) -> String {
    if s < 60.0 {
        format!("{s:.1} s")
    } else if s < 3600.0 {
        format!("{:.0} min {:02.0} s", (s / 60.0).floor(), s % 60.0)
    } else {
        format!("{:.0} h {:02.0} min", (s / 3600.0).floor(), (s % 3600.0) / 60.0)
    }
}

/// The shift's questions (see `gbar::shift`): the sign, and the events to the target precision.
fn shift_text(e: &GravityEstimate) -> String {
    let sign = if e.p_g_negative.is_nan() {
        "P(ḡ < 0): not yet".to_string()
    } else if e.p_g_negative == 0.0 {
        format!(
            "P(ḡ < 0) ≈ 0 (L below e⁻⁴⁰ of its maximum at g ≤ 0; flat prior on ±{:.2} m/s²)",
            e.sign_prior_limit_m_s2
        )
    } else {
        format!(
            "P(ḡ < 0) = {:.2e} (flat prior on ±{:.2} m/s²)",
            e.p_g_negative, e.sign_prior_limit_m_s2
        )
    };
    let pct = |p: f64| {
        let x = 100.0 * p;
        if x >= 0.1 {
            format!("{x:.3}")
        } else {
            format!("{x:.2e}")
        }
    };
    let target = if e.target_rel_precision.is_nan() {
        String::new()
    } else if e.events_to_target.is_nan() && e.truncated {
        format!(
            " · target {} %: no count while the grid cuts the likelihood",
            pct(e.target_rel_precision)
        )
    } else if e.events_to_target.is_nan() {
        format!(" · target {} %: not yet", pct(e.target_rel_precision))
    } else if e.events_to_target == 0.0 {
        format!(" · target {} % reached", pct(e.target_rel_precision))
    } else {
        format!(
            " · target {} %: ≈ {} more chamber events",
            pct(e.target_rel_precision),
            e.events_to_target
        )
    };
    format!("{sign}{target}")
}

fn plain_line(v: &View) -> String {
    let (status, _) = status_text(v);
    match v.state.latest() {
        None => format!("gbar monitor · {status} · {}", v.source),
        Some(e) if e.n_used == 0 => format!(
            "gbar monitor · {status} · run {} · {} · {} · {}",
            e.run_id,
            run_state_text(e),
            counts(e),
            rate_text(v)
        ),
        Some(e) => format!(
            "gbar monitor · {status} · {} · {} · 68 %  [{:.4}, {:.4}] m/s² · 95 %  [{:.4}, {:.4}] m/s²{} · {} · {}",
            run_state_text(e),
            summary(e),
            e.ci68_low_m_s2,
            e.ci68_high_m_s2,
            e.ci95_low_m_s2,
            e.ci95_high_m_s2,
            nuisance_text(v, e),
            shift_text(e),
            rate_text(v)
        ),
    }
}

fn interval(lo: f64, hi: f64) -> String {
    format!(
        "[{lo:.4}, {hi:.4}] m/s²   [{:.5}, {:.5}] × 9.81",
        lo / G0_M_S2,
        hi / G0_M_S2
    )
}

fn draw(f: &mut Frame, v: &View) {
    let area = f.area();
    let rows = Layout::default()
        .direction(Direction::Vertical)
        .constraints([
            Constraint::Length(3),
            Constraint::Length(8),
            Constraint::Length(5),
            Constraint::Min(0),
            Constraint::Length(1),
        ])
        .split(area);
    let (status, colour) = status_text(v);
    let run = v
        .state
        .latest()
        .map_or(String::new(), |e| format!(" · run {}", e.run_id));
    f.render_widget(
        Paragraph::new(Line::from(vec![Span::styled(
            status,
            Style::default().fg(colour).add_modifier(Modifier::BOLD),
        )]))
        .block(Block::bordered().title(format!(" gbar monitor · {}{run} ", v.source))),
        rows[0],
    );

    let estimate_lines = estimate_lines(v);
    f.render_widget(
        Paragraph::new(estimate_lines).block(Block::bordered().title(" estimate of g ")),
        rows[1],
    );

    let event_lines = match v.state.latest() {
        None => vec![Line::from("no estimate received yet")],
        Some(e) => vec![run_state_line(e), Line::from(counts(e)), Line::from(rate_text(v))],
    };
    f.render_widget(
        Paragraph::new(event_lines).block(Block::bordered().title(" events ")),
        rows[2],
    );

    let plots = rows[3];
    if plots.height < 8 || plots.width < 30 {
        f.render_widget(Paragraph::new("(enlarge the terminal to see the plots)"), plots);
    } else {
        let direction = if plots.width >= 2 * plots.height * 2 {
            Direction::Horizontal
        } else {
            Direction::Vertical
        };
        let halves = Layout::default()
            .direction(direction)
            .constraints([Constraint::Percentage(50), Constraint::Percentage(50)])
            .split(plots);
        draw_likelihood(f, halves[0], v);
        draw_history(f, halves[1], v);
    }
    f.render_widget(
        Paragraph::new(Line::from(Span::styled(
            " q or Ctrl-C: quit ",
            Style::default().fg(Color::DarkGray),
        ))),
        rows[4],
    );
}

/// The estimate box: ǧ ± σ (also relative to g0), both intervals, the maximum, and the
/// Cramér–Rao bound at the current N (or why it is not shown).
fn estimate_lines(v: &View) -> Vec<Line<'static>> {
    let bold = Style::default().add_modifier(Modifier::BOLD);
    match v.state.latest().filter(|e| e.n_used > 0 && e.g_mean_m_s2.is_finite()) {
        None => vec![Line::from("no estimate yet: no event used")],
        Some(e) => {
            let crb = match (v.state.expectation, v.computing_crb, v.has_config) {
                (Some(x), _, _) => {
                    let s = x.sigma_m_s2(e.n_used);
                    format!(
                        "Cramér–Rao σ ≥ {s:.4} m/s² at N = {} (σ/σ_CR = {:.2})",
                        e.n_used,
                        e.g_std_m_s2 / s
                    )
                }
                (None, true, _) => "Cramér–Rao bound: computing…".into(),
                (None, false, true) => "Cramér–Rao bound: not available".into(),
                (None, false, false) => "Cramér–Rao bound: give --config".into(),
            };
            vec![
                Line::from(vec![
                    Span::styled(format!("ǧ = {:.4} ± {:.4} m/s²", e.g_mean_m_s2, e.g_std_m_s2), bold),
                    Span::raw(format!(
                        "   ǧ/9.81 = {:.5} ± {:.5}",
                        e.g_mean_m_s2 / G0_M_S2,
                        e.g_std_m_s2 / G0_M_S2
                    )),
                ]),
                Line::from(format!(
                    "68 %  {}{}",
                    interval(e.ci68_low_m_s2, e.ci68_high_m_s2),
                    nuisance_text(v, e)
                )),
                Line::from(format!("95 %  {}", interval(e.ci95_low_m_s2, e.ci95_high_m_s2))),
                Line::from(format!("maximum of the likelihood {:.4} m/s²", e.g_mle_m_s2)),
                Line::from(crb),
                Line::from(shift_text(e)),
            ]
        }
    }
}

fn draw_likelihood(f: &mut Frame, area: Rect, v: &View) {
    let block = Block::bordered().title(" normalised likelihood ℓ(g) ");
    let Some(l) = v.state.likelihood().filter(|l| !l.likelihood.is_empty()) else {
        f.render_widget(Paragraph::new("no likelihood yet").block(block), area);
        return;
    };
    let points = l.points();
    let max = points.iter().map(|p| p.1).fold(0.0, f64::max);
    // Zoom on where ℓ is above 1e-3 of its peak.
    let mut inside = points.iter().filter(|p| p.1 >= 1e-3 * max).map(|p| p.0);
    let first = inside.next().unwrap_or(points[0].0);
    let last = inside.next_back().unwrap_or(first);
    let pad = 0.1 * (last - first).max(4.0 * l.g_step_m_s2);
    let (x0, x1) = (first - pad, last + pad);
    let y1 = if max > 0.0 { 1.05 * max } else { 1.0 };
    let mean_line;
    let mut datasets = vec![line(Some("ℓ(g)"), &points, Color::Cyan)];
    if let Some(e) = v
        .state
        .latest()
        .filter(|e| e.g_mean_m_s2.is_finite() && e.run_id == l.run_id)
    {
        mean_line = [(e.g_mean_m_s2, 0.0), (e.g_mean_m_s2, y1)];
        datasets.push(line(Some("ǧ"), &mean_line, Color::Yellow));
    }
    let chart = chart(
        datasets,
        block.title_bottom(format!(" after {} events used ", l.n_used)),
    )
    .x_axis(
        Axis::default()
            .title("g (m/s²)")
            .bounds([x0, x1])
            .labels(three_labels(x0, x1)),
    )
    .y_axis(
        Axis::default()
            .title("ℓ (s²/m)")
            .bounds([0.0, y1])
            .labels(["0".to_string(), format!("{:.3}", y1)]),
    );
    f.render_widget(chart, area);
}

/// A line through `data` (Braille resolution), in the legend when it has a name.
fn line<'a>(name: Option<&'a str>, data: &'a [(f64, f64)], colour: Color) -> Dataset<'a> {
    let d = Dataset::default()
        .marker(Marker::Braille)
        .graph_type(GraphType::Line)
        .style(Style::default().fg(colour))
        .data(data);
    match name {
        Some(n) => d.name(n),
        None => d,
    }
}

/// A chart with the legend at the top right (hidden when it would cover half the plot).
fn chart<'a>(datasets: Vec<Dataset<'a>>, block: Block<'a>) -> Chart<'a> {
    Chart::new(datasets)
        .block(block)
        .legend_position(Some(LegendPosition::TopRight))
        .hidden_legend_constraints((Constraint::Ratio(1, 2), Constraint::Ratio(1, 2)))
}

/// Axis labels at both ends and the middle.
fn three_labels(lo: f64, hi: f64) -> [String; 3] {
    [
        format!("{lo:.3}"),
        format!("{:.3}", 0.5 * (lo + hi)),
        format!("{hi:.3}"),
    ]
}

/// `10^k` as `1`, `10`, `100`, `1k`, … for the history's logarithmic axis.
fn decade(k: i32) -> String {
    match k {
        0..=2 => format!("{}", 10u64.pow(k as u32)),
        3..=5 => format!("{}k", 10u64.pow(k as u32 - 3)),
        _ => format!("{}M", 10u64.pow((k - 6).max(0) as u32)),
    }
}

fn draw_history(f: &mut Frame, area: Rect, v: &View) {
    let block = Block::bordered().title(" ǧ ± σ against the events used N ");
    let h = v.state.history();
    if h.len() < 2 {
        f.render_widget(
            Paragraph::new("waiting for two estimates with events").block(block),
            area,
        );
        return;
    }
    let x = |n: u64| (n as f64).log10();
    let mean: Vec<(f64, f64)> = h.iter().map(|p| (x(p.n_used), p.g_mean_m_s2)).collect();
    let upper: Vec<(f64, f64)> = h.iter().map(|p| (x(p.n_used), p.g_mean_m_s2 + p.g_std_m_s2)).collect();
    let lower: Vec<(f64, f64)> = h.iter().map(|p| (x(p.n_used), p.g_mean_m_s2 - p.g_std_m_s2)).collect();
    let n_last = h.last().expect("two points").n_used;
    // Vertical range: the band over the upper half (in log N) of the run, so that the first
    // few events' wide band does not flatten the rest.
    let from = (n_last as f64).sqrt() as u64;
    let mut y0 = f64::INFINITY;
    let mut y1 = f64::NEG_INFINITY;
    for p in h.iter().filter(|p| p.n_used >= from) {
        y0 = y0.min(p.g_mean_m_s2 - 1.5 * p.g_std_m_s2);
        y1 = y1.max(p.g_mean_m_s2 + 1.5 * p.g_std_m_s2);
    }
    type Points = Vec<(f64, f64)>;
    let (crb_hi, crb_lo): (Points, Points) = match v.state.expectation {
        Some(e) => {
            let s = e.sigma_m_s2(n_last);
            y0 = y0.min(e.g_m_s2 - 1.5 * s);
            y1 = y1.max(e.g_m_s2 + 1.5 * s);
            h.iter()
                .map(|p| {
                    let s = e.sigma_m_s2(p.n_used);
                    ((x(p.n_used), e.g_m_s2 + s), (x(p.n_used), e.g_m_s2 - s))
                })
                .unzip()
        }
        None => (Vec::new(), Vec::new()),
    };
    if !(y0.is_finite() && y1.is_finite() && y1 > y0) {
        (y0, y1) = (mean[0].1 - 1.0, mean[0].1 + 1.0);
    }
    let decades = x(n_last).ceil().max(1.0) as i32;
    let mut datasets = vec![
        line(Some("ǧ"), &mean, Color::Cyan),
        line(Some("ǧ ± σ"), &upper, Color::Gray),
        line(None, &lower, Color::Gray),
    ];
    if !crb_hi.is_empty() {
        let yellow = Style::default().fg(Color::Yellow);
        datasets.push(
            Dataset::default()
                .name("g ± Cramér–Rao")
                .marker(Marker::Dot)
                .graph_type(GraphType::Scatter)
                .style(yellow)
                .data(&crb_hi),
        );
        datasets.push(
            Dataset::default()
                .marker(Marker::Dot)
                .graph_type(GraphType::Scatter)
                .style(yellow)
                .data(&crb_lo),
        );
    }
    let chart = chart(datasets, block)
        .x_axis(
            Axis::default()
                .title("N (log)")
                .bounds([0.0, decades as f64])
                .labels((0..=decades).map(decade)),
        )
        .y_axis(
            Axis::default()
                .title("g (m/s²)")
                .bounds([y0, y1])
                .labels(three_labels(y0, y1)),
        );
    f.render_widget(chart, area);
}

#[cfg(test)]
mod tests {
    use super::*;

    fn view<'a>(state: &'a MonitorState, configured: Option<&'a (u8, String)>) -> View<'a> {
        View {
            state,
            now_s: 0.0,
            source: "test",
            computing_crb: false,
            has_config: configured.is_some(),
            configured_nuisance: configured,
        }
    }

    #[test]
    fn the_nuisance_note_says_what_the_estimate_says_and_whose_names_the_config_gives() {
        let state = MonitorState::new();
        let mut e = GravityEstimate::empty(gbar::msg::Time::default(), 1);
        let height = (1u8, "disks.height_m ± 0.001 m".to_string());
        let energy = (1u8, "source.excess_energy_ueV ± 3 µeV".to_string());
        let two = (2u8, "disks.height_m ± 0.001 m, disks.radius_m ± 0.001 m".to_string());
        // An estimate with every parameter fixed: nothing, whatever --config says.
        assert_eq!(nuisance_text(&view(&state, Some(&height)), &e), "");
        e.nuisance_count = 1;
        e.nuisance_ci68_width_ratio = 1.0612;
        assert_eq!(
            nuisance_text(&view(&state, None), &e),
            " (marginalised over 1 nuisance parameter: 1.06 × the width with it fixed)"
        );
        // The message does not name the parameter: the config's names are shown as the config's.
        for c in [&height, &energy] {
            let t = nuisance_text(&view(&state, Some(c)), &e);
            assert!(
                t.contains(&format!("1 nuisance parameter (in --config: {})", c.1)),
                "{t}"
            );
        }
        let t = nuisance_text(&view(&state, Some(&two)), &e);
        assert!(t.contains("1 nuisance parameter (not those of --config)"), "{t}");
        // No θ-fixed estimate: no ratio. The two warnings.
        e.nuisance_ci68_width_ratio = f64::NAN;
        e.nuisance_at_prior_limit = true;
        e.nuisance_coarse = true;
        let t = nuisance_text(&view(&state, None), &e);
        assert!(!t.contains("×"), "{t}");
        assert!(t.contains("cut at its prior's limit: do not use the interval"), "{t}");
        assert!(
            t.contains("note: the nuisance parameters' posterior lies on too few nodes (configure more points)"),
            "{t}"
        );
    }
}
