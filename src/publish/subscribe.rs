//! Subscriber-side helpers shared by `grassd listen`, the tests and the benches: open a
//! grassd service once it exists, receive, and tell a live publisher from a dead or absent one.
//!
//! Subscribers only ever `open()` a service, never create it, so the settings are always the
//! daemon's (see the parent module); a subscriber started before the daemon simply retries.
//! Liveness comes from iceoryx2's node monitoring: every sample's iceoryx2 header carries
//! the publishing node's id, and [`Subscription::node_state`] / [`Subscription::reap_dead_nodes`]
//! look that node up among the nodes attached to the service.

use std::fmt::Debug;

use iceoryx2::identifiers::UniqueNodeId;
use iceoryx2::node::{NodeCreationFailure, NodeListFailure, NodeView};
use iceoryx2::port::subscriber::{Subscriber, SubscriberCreateError};
use iceoryx2::port::ReceiveError;
use iceoryx2::prelude::*;
use iceoryx2::sample::Sample;
use iceoryx2::service::builder::publish_subscribe::PublishSubscribeOpenError;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory as PubSubFactory;

use super::{foreign_owner, Resource, FILES_OF_ANOTHER_USER};
use crate::msg::FrameHeader;

/// Why subscribing failed. Each variant names the node or service.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum SubscribeError {
    #[error(
        "iceoryx2 {resource} {name:?}: permission denied: {detail}; run this subscriber as \
         the same user as grassd (iceoryx2 grants access by file ownership)"
    )]
    PermissionDenied {
        resource: Resource,
        name: String,
        /// Which path belongs to whom, when known.
        detail: String,
    },
    #[error("invalid {what} name {name:?}")]
    InvalidName {
        what: &'static str,
        name: String,
        #[source]
        source: Box<dyn std::error::Error + Send + Sync>,
    },
    #[error("cannot create iceoryx2 node {node:?}")]
    Node {
        node: String,
        #[source]
        source: NodeCreationFailure,
    },
    #[error(
        "cannot open service {service:?} (IncompatibleTypes: the publisher's message type, \
         size or alignment differs from this build's, a different grassd format version; \
         ExceedsMaxNumberOfNodes: more processes than the daemon's [publish] max-subscribers \
         allows are attached)"
    )]
    Open {
        service: String,
        #[source]
        source: PublishSubscribeOpenError,
    },
    #[error("cannot create a subscriber on service {service:?}")]
    Subscriber {
        service: String,
        #[source]
        source: SubscriberCreateError,
    },
    #[error("service {service:?}: receive failed")]
    Receive {
        service: String,
        #[source]
        source: ReceiveError,
    },
    #[error("service {service:?}: cannot list its nodes")]
    ListNodes {
        service: String,
        #[source]
        source: NodeListFailure,
    },
}

/// Creates a subscriber-side node. Signal handling is disabled: the caller decides what
/// SIGINT/SIGTERM do.
///
/// # Errors
/// [`SubscribeError::PermissionDenied`] when iceoryx2's files belong to another user.
pub fn node<S: Service>(name: &str) -> Result<Node<S>, SubscribeError> {
    let node_name = NodeName::new(name).map_err(|source| SubscribeError::InvalidName {
        what: "node",
        name: name.to_owned(),
        source: Box::new(source),
    })?;
    NodeBuilder::new()
        .name(&node_name)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<S>()
        .map_err(|source| {
            let detail = foreign_owner();
            if source == NodeCreationFailure::InsufficientPermissions || detail.is_some() {
                SubscribeError::PermissionDenied {
                    resource: Resource::Node,
                    name: name.to_owned(),
                    detail: detail.unwrap_or_else(|| FILES_OF_ANOTHER_USER.to_owned()),
                }
            } else {
                SubscribeError::Node {
                    node: name.to_owned(),
                    source,
                }
            }
        })
}

/// What iceoryx2 knows about a publisher's node.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Liveness {
    /// The node's process holds its monitoring lock.
    Alive,
    /// The process is gone without cleaning up (crash, SIGKILL).
    Dead,
    /// The node is no longer attached to the service (clean exit, or already cleaned up).
    Gone,
    /// iceoryx2 cannot tell (permissions or inconsistent state).
    Unknown,
}

/// A dead node that was attached to a service.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DeadNode {
    pub id: UniqueNodeId,
    pub name: String,
    pub pid: Option<i32>,
    /// Whether this call removed its stale resources (false: someone else did or is doing it).
    pub cleaned: bool,
}

struct Conn<S: Service, T: Debug + ZeroCopySend + 'static> {
    factory: PubSubFactory<S, T, ()>,
    sub: Subscriber<S, T, ()>,
}

/// One grassd service a subscriber follows; opens it lazily.
pub struct Subscription<S: Service, T: Debug + ZeroCopySend + 'static> {
    name: String,
    service_name: ServiceName,
    conn: Option<Conn<S, T>>,
}

impl<S: Service, T: Debug + ZeroCopySend + 'static> Subscription<S, T> {
    /// A subscription to `service` (not opened yet).
    ///
    /// # Errors
    /// [`SubscribeError::InvalidName`].
    pub fn new(service: &str) -> Result<Self, SubscribeError> {
        Ok(Self {
            name: service.to_owned(),
            service_name: service_name_of(service)?,
            conn: None,
        })
    }

    pub fn name(&self) -> &str {
        &self.name
    }

    pub fn is_connected(&self) -> bool {
        self.conn.is_some()
    }

    /// Opens the service and creates the subscriber unless already done. `Ok(false)`: the
    /// service does not exist (yet), try again later.
    ///
    /// # Errors
    /// Permission problems, incompatible types (another format version), other iceoryx2
    /// failures.
    pub fn connect(&mut self, node: &Node<S>) -> Result<bool, SubscribeError> {
        if self.conn.is_some() {
            return Ok(true);
        }
        let factory = match node
            .service_builder(&self.service_name)
            .publish_subscribe::<T>()
            .open()
        {
            Ok(f) => f,
            Err(e) => return open_failure(&self.name, e),
        };
        let sub = subscriber_of(&factory, &self.name)?;
        self.conn = Some(Conn { factory, sub });
        Ok(true)
    }

    /// The next sample, if any (never blocks). `Ok(None)` also when not connected.
    ///
    /// # Errors
    /// [`SubscribeError::Receive`].
    pub fn receive(&mut self) -> Result<Option<Sample<S, T, ()>>, SubscribeError> {
        let Some(c) = &self.conn else {
            return Ok(None);
        };
        c.sub.receive().map_err(|source| SubscribeError::Receive {
            service: self.name.clone(),
            source,
        })
    }

    /// Publishers attached to the service (dead ones included until cleaned up).
    pub fn publishers(&self) -> Option<usize> {
        self.conn
            .as_ref()
            .map(|c| c.factory.dynamic_config().number_of_publishers())
    }

    /// The iceoryx2 node ids of the attached publishers.
    pub fn publisher_nodes(&self) -> Vec<UniqueNodeId> {
        let mut v = Vec::new();
        if let Some(c) = &self.conn {
            c.factory.dynamic_config().list_publishers(|p| {
                v.push(p.node_id);
                CallbackProgression::Continue
            });
        }
        v
    }

    /// The liveness of node `id` among the nodes attached to this service.
    ///
    /// # Errors
    /// [`SubscribeError::ListNodes`].
    pub fn node_state(&self, id: &UniqueNodeId) -> Result<Liveness, SubscribeError> {
        let Some(c) = &self.conn else {
            return Ok(Liveness::Gone);
        };
        let mut state = Liveness::Gone;
        c.factory
            .nodes(|n| {
                if n.node_id() != id {
                    return CallbackProgression::Continue;
                }
                state = match n {
                    NodeState::Alive(_) => Liveness::Alive,
                    NodeState::Dead(_) => Liveness::Dead,
                    NodeState::Inaccessible(_) | NodeState::Undefined(_) => Liveness::Unknown,
                };
                CallbackProgression::Stop
            })
            .map_err(|source| SubscribeError::ListNodes {
                service: self.name.clone(),
                source,
            })?;
        Ok(state)
    }

    /// Finds the dead nodes attached to this service and removes their stale resources (so a
    /// restarted daemon finds a clean service and the dead publisher's slot is freed).
    ///
    /// # Errors
    /// [`SubscribeError::ListNodes`].
    pub fn reap_dead_nodes(&self) -> Result<Vec<DeadNode>, SubscribeError> {
        let Some(c) = &self.conn else {
            return Ok(Vec::new());
        };
        let mut dead = Vec::new();
        c.factory
            .nodes(|n| {
                if let NodeState::Dead(view) = n {
                    dead.push(view);
                }
                CallbackProgression::Continue
            })
            .map_err(|source| SubscribeError::ListNodes {
                service: self.name.clone(),
                source,
            })?;
        Ok(dead
            .into_iter()
            .map(|view| {
                let id = *view.id();
                let (name, pid) = match view.details() {
                    Some(d) => (d.name().as_str().to_owned(), Some(d.process_id().value())),
                    None => (String::new(), None),
                };
                let cleaned = view.try_remove_stale_resources().is_ok();
                DeadNode {
                    id,
                    name,
                    pid,
                    cleaned,
                }
            })
            .collect())
    }
}

fn service_name_of(service: &str) -> Result<ServiceName, SubscribeError> {
    ServiceName::new(service).map_err(|source| SubscribeError::InvalidName {
        what: "service",
        name: service.to_owned(),
        source: Box::new(source),
    })
}

/// A failed open: `Ok(false)` when the service is not there (yet), else the error.
fn open_failure(service: &str, e: PublishSubscribeOpenError) -> Result<bool, SubscribeError> {
    match e {
        PublishSubscribeOpenError::DoesNotExist
        | PublishSubscribeOpenError::IsMarkedForDestruction
        | PublishSubscribeOpenError::HangsInCreation => Ok(false),
        PublishSubscribeOpenError::InsufficientPermissions => {
            Err(SubscribeError::PermissionDenied {
                resource: Resource::Service,
                name: service.to_owned(),
                detail: foreign_owner().unwrap_or_else(|| FILES_OF_ANOTHER_USER.to_owned()),
            })
        }
        source => Err(SubscribeError::Open {
            service: service.to_owned(),
            source,
        }),
    }
}

fn subscriber_of<S: Service, T: Debug + IceoryxSend + ?Sized, H: Debug + ZeroCopySend>(
    factory: &PubSubFactory<S, T, H>,
    service: &str,
) -> Result<Subscriber<S, T, H>, SubscribeError> {
    factory
        .subscriber_builder()
        .create()
        .map_err(|source| SubscribeError::Subscriber {
            service: service.to_owned(),
            source,
        })
}

/// A subscription to a camera's raw frame service, `<prefix>/<camera>/frame` (published only
/// with `[publish] frames = true`): RGB8 bytes with a [`FrameHeader`] user header. Apart from
/// [`Subscription`] because iceoryx2 opens a slice payload with a user header through
/// another builder.
pub struct FrameSubscription<S: Service> {
    name: String,
    service_name: ServiceName,
    sub: Option<Subscriber<S, [u8], FrameHeader>>,
}

impl<S: Service> FrameSubscription<S> {
    /// A subscription to `service` (not opened yet).
    ///
    /// # Errors
    /// [`SubscribeError::InvalidName`].
    pub fn new(service: &str) -> Result<Self, SubscribeError> {
        Ok(Self {
            name: service.to_owned(),
            service_name: service_name_of(service)?,
            sub: None,
        })
    }

    pub fn name(&self) -> &str {
        &self.name
    }

    /// As [`Subscription::connect`].
    ///
    /// # Errors
    /// As [`Subscription::connect`].
    pub fn connect(&mut self, node: &Node<S>) -> Result<bool, SubscribeError> {
        if self.sub.is_some() {
            return Ok(true);
        }
        let factory = match node
            .service_builder(&self.service_name)
            .publish_subscribe::<[u8]>()
            .user_header::<FrameHeader>()
            .open()
        {
            Ok(f) => f,
            Err(e) => return open_failure(&self.name, e),
        };
        self.sub = Some(subscriber_of(&factory, &self.name)?);
        Ok(true)
    }

    /// The next frame, if any (never blocks). `Ok(None)` also when not connected.
    ///
    /// # Errors
    /// [`SubscribeError::Receive`].
    pub fn receive(&mut self) -> Result<Option<Sample<S, [u8], FrameHeader>>, SubscribeError> {
        let Some(sub) = &self.sub else {
            return Ok(None);
        };
        sub.receive().map_err(|source| SubscribeError::Receive {
            service: self.name.clone(),
            source,
        })
    }
}

/// Camera ids of the `<prefix>/<camera>/mask` publish-subscribe services that exist now
/// (sorted, deduplicated). Listing failures yield what was found so far.
pub fn discover_mask_cameras<S: Service>(prefix: &str) -> Vec<String> {
    let head = format!("{prefix}/");
    let mut found = Vec::new();
    let _ = S::list(Config::global_config(), |details| {
        let cfg = &details.static_details;
        if matches!(
            cfg.messaging_pattern(),
            iceoryx2::service::static_config::messaging_pattern::MessagingPattern::PublishSubscribe(
                _
            )
        ) {
            if let Some(cam) = cfg
                .name()
                .as_str()
                .strip_prefix(&head)
                .and_then(|rest| rest.strip_suffix("/mask"))
            {
                if !cam.is_empty() && !cam.contains('/') {
                    found.push(cam.to_owned());
                }
            }
        }
        CallbackProgression::Continue
    });
    found.sort();
    found.dedup();
    found
}
