//! `mqnav-sitl copter`: the flight driver from the command line.

use super::figures::Figures;
use super::flight::{self, Autopilot, Companion, Network, Plan, Shape};
use super::process::{self, SitlOptions};
use anyhow::{Context, Result};
use std::path::PathBuf;

#[derive(clap::Args, Debug)]
#[command(
    long_about = "Fly a real ArduCopter with mqnavd beside it: start ArduCopter SITL \
(../shared/ardupilot-sitl/arducopter, by PID, in a temporary folder; killed at the end) or connect to \
a running autopilot (--connection, and --companion for mqnavd's link to it), set the parameters \
(verified by PARAM_VALUE) and reboot, start mqnavd on the companion's port (SITL's SERIAL1, TCP \
5762 + 10*instance) with the shipped config/ardupilot.yaml (or --daemon-config), arm in GUIDED, take off to 10 m, fly a 50-m box at 4.5 m/s (--shape, --side, --speed), cut the GPS \
(SIM_GPS1_ENABLE = 0) for --cut s and restore it. Truth from SIMSTATE. Prints ArduPilot's \
horizontal error at +10/+30/+60 s of the cut, its RMSE in the box (lag removed), mqnavd's errors \
and mean horizontal NEES, pose steps beyond the jump rule, EKF failsafe, the source-set switch \
times, the simulated copter's rotor drag fitted on SIMSTATE (the ratio k0 is the \
estimator.constraints.drag.k_per_s to configure), every STATUSTEXT; writes OUT/figures.json, \
mqnavd's config, log and tlog.\n\n\
Example (the issue's GPS-cut flight, the shipped config's network, SITL's fitted drag):\n  mqnav-sitl copter --speedup 5 --drag-k 0.25 --drag-k2 0.036\n\
Network off: --no-network. ArduPilot alone: --no-mqnavd. ExternalNav as the primary source: --external-nav-primary --cut 0.\n\n\
A bench autopilot (--connection, --companion): the same parameters and reboot; SIM_GPS1_ENABLE and \
SIMSTATE exist only in SITL, so fly it with --cut 0 (truth-based figures stay empty; mqnavd's \
side is still recorded). Keep props off."
)]
pub struct CopterArgs {
    /// A running autopilot (a ground station's link to it, e.g. tcpout:127.0.0.1:5760,
    /// serial:/dev/ttyACM0:115200) instead of starting SITL.
    #[arg(long)]
    pub connection: Option<String>,
    /// With --connection: mqnavd's connection string to the autopilot.
    #[arg(long)]
    pub companion: Option<String>,
    /// The SITL binary (default $ARDUCOPTER_SITL or ../shared/ardupilot-sitl/arducopter).
    #[arg(long)]
    pub sitl: Option<PathBuf>,
    /// SITL instance (ports 5760 + 10 * N).
    #[arg(long, default_value_t = 0)]
    pub instance: u16,
    /// SITL speed-up over real time.
    #[arg(long, default_value_t = 1.0)]
    pub speedup: f64,
    /// Fly ArduPilot alone.
    #[arg(long)]
    pub no_mqnavd: bool,
    /// mqnavd binary (default as for `fly`).
    #[arg(long)]
    pub daemon: Option<PathBuf>,
    /// Another network model, used in outages (default: the configuration's, as it says: the
    /// shipped config's quadrotor network in outages behind its gates).
    #[arg(long, conflicts_with = "no_network")]
    pub model: Option<PathBuf>,
    /// No network: inertial dead reckoning, the barometer and the constraints only.
    #[arg(long)]
    pub no_network: bool,
    /// A rotor-drag k fitted for the airframe (SITL's copter: 0.45, the ratio k0 printed):
    /// estimator.constraints.drag.k_per_s, and sigma_m_s2 1.0 for a fitted k.
    #[arg(long)]
    pub drag_k: Option<f64>,
    /// With --drag-k: the quadratic term of f = −(k + k2·|v|)·v, 1/m (SITL's copter: --drag-k
    /// 0.25 --drag-k2 0.036, the fit's "f = −a·v − b·v|v|"): drag.quadratic_per_m.
    #[arg(long, requires = "drag_k")]
    pub drag_k2: Option<f64>,
    /// mqnavd's configuration to start from (default: the shipped config/ardupilot.yaml); the
    /// flight sets the link, model, key and source switching over it (OUT/mqnavd.yaml).
    #[arg(long)]
    pub daemon_config: Option<PathBuf>,
    /// EKF3 source set 1 = ExternalNav (mqnavd's poses) instead of GPS.
    #[arg(long)]
    pub external_nav_primary: bool,
    /// GPS cut, s (0: none).
    #[arg(long, default_value_t = 60.0)]
    pub cut: f64,
    /// Laps before the cut.
    #[arg(long, default_value_t = 1.0)]
    pub laps: f64,
    /// The shape flown: box (a square), line (out and back).
    #[arg(long, value_enum, default_value = "box")]
    pub shape: Shape,
    /// The box's side or the line's length, m.
    #[arg(long, default_value_t = 50.0)]
    pub side: f32,
    /// Speed along the shape, m/s.
    #[arg(long, default_value_t = 4.5)]
    pub speed: f32,
    /// Seconds flown after the restore.
    #[arg(long, default_value_t = 20.0)]
    pub after: f64,
    /// More ArduPilot parameters, NAME=VALUE (repeatable), e.g. SIM_GPS1_LAG_MS=0.
    #[arg(long, value_parser = parse_param)]
    pub param: Vec<(String, f32)>,
    /// Output folder.
    #[arg(long, default_value = "out/copter")]
    pub out: PathBuf,
    /// Stay on the pad, disarmed: no take-off; the GPS cut (--cut) and --after there.
    #[arg(long)]
    pub on_ground: bool,
}

pub fn run_cli(a: CopterArgs) -> Result<()> {
    // A set-point ArduCopter can fly (WPNAV_SPEED's range is up to 20 m/s).
    if !(a.side >= 5.0 && a.side <= 1000.0) {
        anyhow::bail!("--side {} m: must be in [5, 1000]", a.side);
    }
    if !(a.speed > 0.0 && a.speed <= 15.0) {
        anyhow::bail!("--speed {} m/s: must be in (0, 15]", a.speed);
    }
    let autopilot = match &a.connection {
        Some(c) => Autopilot::Running {
            connection: c.clone(),
            companion: a
                .companion
                .clone()
                .context("--connection needs --companion (mqnavd's connection string)")?,
        },
        None => {
            let bin = match &a.sitl {
                Some(p) => p.clone(),
                None => process::locate().with_context(|| {
                    format!(
                        "ArduCopter SITL not found at {}",
                        process::expected_location()
                    )
                })?,
            };
            Autopilot::Sitl(SitlOptions::new(bin, a.instance, a.speedup))
        }
    };
    let companion = if a.no_mqnavd {
        None
    } else {
        let bin = match &a.daemon {
            Some(d) => d.clone(),
            None => crate::daemon::locate()?,
        };
        let mut c = Companion::new(bin);
        if let Some(m) = &a.model {
            if !m.is_file() {
                anyhow::bail!("--model {}: no such file", m.display());
            }
        }
        c.network = match (&a.model, a.no_network) {
            (Some(m), _) => Network::Model(m.clone()),
            (None, true) => Network::Off,
            (None, false) => Network::AsConfigured,
        };
        // ExternalNav in both source sets: nothing to switch.
        c.ekf_source_switching = !a.external_nav_primary;
        c.fitted_drag_k = a.drag_k;
        c.fitted_drag_k2 = a.drag_k2;
        if let Some(x) = &a.daemon_config {
            c.config = x.clone();
        }
        Some(c)
    };
    let plan = Plan {
        external_nav_primary: a.external_nav_primary,
        laps_before: a.laps,
        shape: a.shape,
        side_m: a.side,
        speed_m_s: a.speed,
        gps_cut_s: (a.cut > 0.0).then_some(a.cut),
        after_s: a.after,
        params: a.param.clone(),
        fly: !a.on_ground,
        ..Plan::default()
    };
    let flown = flight::fly(&autopilot, companion.as_ref(), &plan, &a.out, None)?;
    let g = Figures::of(&flown);
    print!("{}", g.print());
    let json = a.out.join("figures.json");
    std::fs::write(&json, serde_json::to_string_pretty(&g)?)
        .with_context(|| format!("writing {}", json.display()))?;
    println!("wrote {}", json.display());
    Ok(())
}

fn parse_param(s: &str) -> Result<(String, f32), String> {
    let (k, v) = s
        .split_once('=')
        .ok_or_else(|| format!("{s:?}: expected NAME=VALUE"))?;
    let v: f32 = v
        .parse()
        .map_err(|e| format!("{s:?}: the value is not a number ({e})"))?;
    if k.is_empty() || k.len() > 16 {
        return Err(format!("{s:?}: a parameter name has 1 to 16 characters"));
    }
    Ok((k.to_string(), v))
}
