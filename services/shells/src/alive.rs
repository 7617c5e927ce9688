//! Liveliness: each service declares its token `hwlv/<robot>/alive/<service>` once it is ready
//! to serve (its subscriptions and publishers matched), and the services that depend on others
//! watch theirs. A process that dies (SIGKILL included) loses its token as soon as its zenoh
//! links close, so the others know at once, not after a timeout of their own.
//!
//! [`Alive`] is the pure part: which services are up, and which were up and are gone; the shells
//! feed it from a zenoh liveliness subscriber ([`watch_alive`]).

use anyhow::anyhow;
use tokio::sync::watch;

use hwlv_protocol as proto;
use proto::Service;

/// Which services of one robot have a liveliness token, and which had one.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Alive {
    up: [bool; 5],
    seen: [bool; 5],
}

fn index(s: Service) -> usize {
    Service::ALL.iter().position(|x| *x == s).unwrap_or(0)
}

impl Alive {
    /// A token of `service` appeared (`true`) or was withdrawn (`false`).
    pub fn set(&mut self, service: Service, up: bool) {
        self.up[index(service)] = up;
        self.seen[index(service)] |= up;
    }

    /// Whether `service` has its token now.
    pub fn is_up(&self, service: Service) -> bool {
        self.up[index(service)]
    }

    /// Whether `service` had a token and has lost it: it was running and is gone. A service
    /// not yet seen is not lost (the others start before it, as at any start-up).
    pub fn lost(&self, service: Service) -> bool {
        self.seen[index(service)] && !self.up[index(service)]
    }

    /// The services of `among` that are lost, in order.
    pub fn lost_among(&self, among: &[Service]) -> Vec<Service> {
        among.iter().copied().filter(|s| self.lost(*s)).collect()
    }
}

/// Declares the liveliness token of `service`; it lives as long as the returned value (and the
/// session).
pub async fn declare_alive(
    session: &zenoh::Session,
    robot: &proto::RobotId,
    service: Service,
) -> anyhow::Result<zenoh::liveliness::LivelinessToken> {
    let key = service.alive_key(robot);
    session
        .liveliness()
        .declare_token(key.clone())
        .await
        .map_err(|e| anyhow!("declaring the liveliness token {key}: {e}"))
}

/// Watches the liveliness tokens of every service of `robot` (those already declared first):
/// the receiver always holds the latest [`Alive`]. Keep the subscriber as long as the watch.
pub async fn watch_alive(
    session: &zenoh::Session,
    robot: &proto::RobotId,
) -> anyhow::Result<(zenoh::pubsub::Subscriber<()>, watch::Receiver<Alive>)> {
    let (tx, rx) = watch::channel(Alive::default());
    let key = proto::alive_pattern(robot);
    let mine = robot.clone();
    let sub = session
        .liveliness()
        .declare_subscriber(key.clone())
        .history(true)
        .callback(move |sample| {
            let Some((robot, service)) = Service::parse_alive_key(sample.key_expr().as_str())
            else {
                return;
            };
            if robot != mine {
                return;
            }
            let up = sample.kind() == zenoh::sample::SampleKind::Put;
            tx.send_modify(|a| a.set(service, up));
        })
        .await
        .map_err(|e| anyhow!("watching the liveliness tokens {key}: {e}"))?;
    Ok((sub, rx))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_service_is_lost_only_once_it_was_up() {
        let mut a = Alive::default();
        assert!(!a.lost(Service::Planner), "not started yet is not lost");
        a.set(Service::Planner, true);
        assert!(a.is_up(Service::Planner) && !a.lost(Service::Planner));
        a.set(Service::Planner, false);
        assert!(a.lost(Service::Planner));
        assert_eq!(
            a.lost_among(&[Service::Sensing, Service::Planner]),
            vec![Service::Planner]
        );
        a.set(Service::Planner, true);
        assert!(!a.lost(Service::Planner), "restarted");
    }
}
