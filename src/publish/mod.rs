//! The daemon's side of the iceoryx2 transport: one node, one latest-wins publisher per
//! service, and the helpers subscribers (`grassd listen`, tests, benches) share.
//!
//! # Services
//! | service | payload | user header | one per |
//! |---|---|---|---|
//! | `<prefix>/<camera>/mask` | [`msg::Mask`] (16 504 B) | `()` | camera |
//! | `<prefix>/freespace` | [`msg::Freespace`] (13 032 B) | `()` | daemon |
//! | `<prefix>/<camera>/frame` (only with `frames = true`) | `[u8]`, `height * stride` bytes | [`msg::FrameHeader`] | camera |
//!
//! `<prefix>` is [`PublishConfig::service_prefix`], `grassd` unless configured otherwise
//! (tests use a unique prefix each so they can run in parallel). The message layout and its
//! conventions (REP 103 robot frame, REP 117 NaN = no measurement, status flags) are
//! documented in [`crate::msg`]; in short:
//! - x forward, y left, z up; bearings counter-clockwise from +x in radians; metres.
//! - A freespace bin is `OBSTACLE` (range = obstacle), `VIEW_LIMIT` (free up to range, unseen
//!   beyond) or `UNKNOWN` (range NaN). Anything unknown is not drivable.
//! - [`msg::Header::flags`]: `DEGRADED`, `STALE`, `CAMERA_DOWN`, `STOPPING`; `0` is OK.
//!
//! # Why the service settings are what they are (latest wins)
//! A controller wants the newest mask and freespace, never a queue of old ones, and a slow,
//! stuck or dead controller must never slow the daemon. So every service is created with
//! `history_size(1)` (a subscriber that connects late gets the latest sample at once — iceoryx2
//! hands history over when the publisher next publishes or calls
//! [`Publisher::update_connections`], which the daemon does on every tick),
//! `subscriber_max_buffer_size(2)` and `enable_safe_overflow(true)` (when a subscriber's buffer
//! is full the publisher overwrites the oldest sample in it instead of waiting), and
//! `subscriber_max_borrowed_samples(2)` (a subscriber that holds samples cannot drain the
//! publisher's pool: the pool is sized for every subscriber's buffer plus its borrows).
//! Publishing is therefore wait-free with respect to subscribers; a subscriber that misses
//! samples sees a gap in [`msg::Header::sequence`].
//!
//! # What the publisher fills in
//! [`Publisher::publish_mask`] / [`Publisher::publish_freespace`] loan the sample in shared
//! memory, zero it in place (no 16 KB stack copy), let the caller's closure fill it, then set `version`, `sequence` (0, 1, 2, … per service and per daemon
//! run), `publish_monotonic_ns`/`publish_realtime_ns` (just before sending; for the daemon's
//! freespace, the instant it judged the cameras' freshness, microseconds before) and, for
//! per-camera messages, `camera_index` and `camera_id`. Everything else — capture times,
//! flags, `camera_mask`, the payload — is the caller's. The sequence restarts at 0 when the
//! daemon restarts; subscribers treat a sequence that goes backwards as a restart, not a gap.
//!
//! Heap: grassd allocates nothing per publish, but iceoryx2 0.10 allocates one small `Arc`
//! per loan (its per-sample shared state, `ChunkMutSharedState::new`), which no loan API
//! avoids; `tests/publish.rs` pins that a publish allocates exactly as often as a bare
//! iceoryx2 loan + send and that receiving allocates nothing.
//!
//! # Stale data and a dead daemon
//! Subscribers must judge freshness themselves: compare `capture_monotonic_ns` with their own
//! CLOCK_MONOTONIC and treat anything older than their deadline as no data, whatever the
//! flags say. The daemon has no way to tell a controller that it died, so:
//! - **silence**: no new sample within the subscriber's timeout (`grassd listen
//!   --timeout-ms`) means "no data";
//! - **publisher death**: iceoryx2 tracks every node's liveness (a lock held by the owning
//!   process, released by the kernel when it dies, even on SIGKILL). A subscriber lists the
//!   nodes attached to the service (`PortFactory::nodes`) and sees the daemon's node as
//!   `NodeState::Dead`; it may then remove the stale resources
//!   (`DeadNodeView::try_remove_stale_resources`, done by [`subscribe::Subscription`]).
//!   A restarted daemon cleans up dead nodes itself when its node is created, opens the same
//!   services, and existing subscribers receive from it without reconnecting.
//!
//! # Same user only
//! iceoryx2 keeps its state in files (`/tmp/iceoryx2/`, `/dev/shm/iox2_*`) that only their
//! owner may open. Run the controller as the same user as the daemon. Otherwise iceoryx2
//! fails — at node creation, with `InsufficientPermissions` or (for a foreign-owned
//! `/tmp/iceoryx2`) just `InternalError` — and [`PublishError::PermissionDenied`] /
//! [`subscribe::SubscribeError::PermissionDenied`] turn that into a message naming the path,
//! its owner and our uid (see [`foreign_owner`]) — never silence. A `/tmp/iceoryx2` left
//! behind by root locks every other user out the same way; the test
//! `a_listener_running_as_another_user_gets_a_clear_permission_error_not_silence` runs
//! `grassd listen` as `nobody` against a root publisher.
//!
//! # Threads
//! [`Publisher`] defaults to [`pooled::PooledIpc`]: `ipc_threadsafe::Service` (so it is `Send`
//! and can live in the pipeline's result-sink thread) with pooled per-loan bookkeeping, so
//! publishing allocates nothing per sample. It is wire-compatible with `ipc::Service`
//! subscribers (the differences are only in-process locking and where that bookkeeping lives). The core is generic over
//! `S: iceoryx2::service::Service`: tests use `local::Service` through [`Publisher::create`].
//! iceoryx2's own signal handling is disabled (`SignalHandlingMode::Disabled`): the daemon
//! owns SIGINT/SIGTERM.

use std::fmt::Debug;

use iceoryx2::node::{NodeCreationFailure, NodeView};
use iceoryx2::port::publisher::{Publisher as IoxPublisher, PublisherCreateError};
use iceoryx2::port::update_connections::{ConnectionFailure, UpdateConnections};
use iceoryx2::port::{LoanError, SendError};
use iceoryx2::prelude::*;
use iceoryx2::service::builder::publish_subscribe::{
    PublishSubscribeCreateError, PublishSubscribeOpenError, PublishSubscribeOpenOrCreateError,
};
use iceoryx2::service::port_factory::publish_subscribe::PortFactory as PubSubFactory;

use crate::msg::{self, FrameHeader, Freespace, Mask};

pub mod dump;
pub mod pooled;
pub mod subscribe;

/// Samples a late subscriber receives at once when it connects.
pub const HISTORY_SIZE: usize = 1;
/// Samples a subscriber's queue holds before the publisher overwrites the oldest.
pub const SUBSCRIBER_BUFFER: usize = 2;
/// Samples a subscriber may hold at the same time.
pub const SUBSCRIBER_BORROWED: usize = 2;
/// Publishers per service: the daemon's, plus one slot for a restarted daemon while iceoryx2
/// has not yet removed a dead predecessor's port.
pub const MAX_PUBLISHERS: usize = 2;
/// Nodes that may attach to one service at least (daemon + subscribers + headroom); more when
/// `max-subscribers` asks for more ([`max_nodes`]).
pub const MAX_NODES: usize = 32;

/// Nodes a service with `max_subscribers` subscribers must admit: one per subscriber process,
/// one per publisher (the daemon, and a restarted one while its dead predecessor lingers),
/// and one spare; never fewer than [`MAX_NODES`].
pub fn max_nodes(max_subscribers: usize) -> usize {
    MAX_NODES.max(max_subscribers + MAX_PUBLISHERS + 1)
}
/// Subscribers per frame service: frames are large, so fewer and with a one-sample queue.
pub const FRAME_MAX_SUBSCRIBERS: usize = 4;
/// Initial frame data segment: one 640x480 RGB8 frame per sample; larger frames grow it
/// (power-of-two reallocation, once).
pub const FRAME_INITIAL_BYTES: usize = 640 * 480 * 3;

/// `[publish]` in the daemon config.
///
/// ```toml
/// [publish]
/// frames = false            # also publish <prefix>/<camera>/frame (RGB8)
/// service-prefix = "grassd" # first component of every service name
/// max-subscribers = 8       # per mask/freespace service
/// ```
#[derive(Debug, Clone, PartialEq, Eq, serde::Deserialize, serde::Serialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields, default)]
pub struct PublishConfig {
    /// Publish `<prefix>/<camera>/frame` too (default false).
    pub frames: bool,
    /// First component of every service name (default `grassd`). Must not contain `/`.
    pub service_prefix: String,
    /// Subscribers each mask/freespace service accepts (default 8).
    pub max_subscribers: usize,
}

impl Default for PublishConfig {
    fn default() -> Self {
        Self {
            frames: false,
            service_prefix: msg::service::DEFAULT_PREFIX.to_owned(),
            max_subscribers: 8,
        }
    }
}

/// What in iceoryx2 could not be accessed (for [`PublishError::PermissionDenied`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Resource {
    Node,
    Service,
}

impl std::fmt::Display for Resource {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Resource::Node => "node",
            Resource::Service => "service",
        })
    }
}

/// Why publishing failed. Each variant names the node or service.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum PublishError {
    #[error(
        "iceoryx2 {resource} {name:?}: permission denied: {detail}; the daemon and its \
         subscribers must run as the same user (iceoryx2 grants access by file ownership)"
    )]
    PermissionDenied {
        resource: Resource,
        name: String,
        /// Which path belongs to whom, when known.
        detail: String,
    },
    #[error("invalid {what} name {name:?} (iceoryx2 {what} names are 1 to {max_len} bytes)")]
    InvalidName {
        what: &'static str,
        name: String,
        /// iceoryx2's limit for this kind of name.
        max_len: usize,
        #[source]
        source: Box<dyn std::error::Error + Send + Sync>,
    },
    #[error(
        "invalid service prefix {prefix:?}: must be 1..={MAX_PREFIX_LEN} bytes of printable ASCII and contain no '/'"
    )]
    InvalidPrefix { prefix: String },
    #[error("{count} cameras configured, at most {max} can be published", max = msg::MAX_CAMERAS)]
    TooManyCameras { count: usize },
    #[error(
        "service {service:?} already has a publisher in a live process (node {node}): another \
         grassd with the same [publish] service-prefix is running; stop it, or give this one \
         another service-prefix"
    )]
    AlreadyPublished { service: String, node: String },
    #[error("cannot create iceoryx2 node {node:?}")]
    Node {
        node: String,
        #[source]
        source: NodeCreationFailure,
    },
    #[error("cannot create or open service {service:?}")]
    Service {
        service: String,
        #[source]
        source: PublishSubscribeOpenOrCreateError,
    },
    #[error("cannot create a publisher on service {service:?}")]
    Port {
        service: String,
        #[source]
        source: PublisherCreateError,
    },
    #[error("camera index {camera} does not exist ({count} cameras configured)")]
    NoSuchCamera { camera: usize, count: usize },
    #[error("frame publishing is off (publish.frames = false)")]
    FramesDisabled,
    #[error(
        "camera {camera:?}: frame of {got} bytes does not match its header \
         ({width}x{height}, stride {stride}: want {want} bytes, stride >= 3*width)"
    )]
    FrameSize {
        camera: String,
        width: u32,
        height: u32,
        stride: u32,
        want: usize,
        got: usize,
    },
    #[error("service {service:?}: cannot loan a sample")]
    Loan {
        service: String,
        #[source]
        source: LoanError,
    },
    #[error("service {service:?}: cannot connect to every subscriber")]
    Connections {
        service: String,
        #[source]
        source: ConnectionFailure,
    },
    #[error("service {service:?}: cannot send a sample")]
    Send {
        service: String,
        #[source]
        source: SendError,
    },
}

/// `true` when an iceoryx2 open-or-create error is a permission problem.
fn is_permission(e: &PublishSubscribeOpenOrCreateError) -> bool {
    matches!(
        e,
        PublishSubscribeOpenOrCreateError::PublishSubscribeOpenError(
            PublishSubscribeOpenError::InsufficientPermissions
        ) | PublishSubscribeOpenOrCreateError::PublishSubscribeCreateError(
            PublishSubscribeCreateError::InsufficientPermissions
        )
    )
}

/// Message types whose all-zero bit pattern is a valid value, so a loaned sample can be
/// initialised in place with one `memset`.
///
/// # Safety
/// Implement only for `#[repr(C)]` types made of integers, floats and arrays of them.
#[allow(unsafe_code)]
unsafe trait ZeroIsValid: Sized {}
// SAFETY: Mask, Freespace: repr(C), only u8/u32/u64/f32 fields and arrays (see crate::msg).
#[allow(unsafe_code)]
unsafe impl ZeroIsValid for Mask {}
// SAFETY: as above.
#[allow(unsafe_code)]
unsafe impl ZeroIsValid for Freespace {}

/// One service's publisher and its sequence counter.
struct Channel<S: Service, P: Debug + IceoryxSend + ?Sized + 'static, U: Debug + ZeroCopySend> {
    name: String,
    factory: PubSubFactory<S, P, U>,
    port: IoxPublisher<S, P, U>,
    next_sequence: u64,
}

impl<S: Service, P: Debug + IceoryxSend + ?Sized + 'static, U: Debug + ZeroCopySend>
    Channel<S, P, U>
{
    fn take_sequence(&mut self) -> u64 {
        let s = self.next_sequence;
        self.next_sequence += 1;
        s
    }
}

/// Stamps the publisher-owned header fields: the publish times are `at` (monotonic,
/// realtime) or, without it, now.
fn stamp(h: &mut msg::Header, sequence: u64, at: Option<(u64, u64)>) {
    let (mono, real) = at.unwrap_or_else(crate::frame::now_ns);
    h.version = msg::FORMAT_VERSION;
    h.sequence = sequence;
    h.publish_monotonic_ns = mono;
    h.publish_realtime_ns = real;
}

fn send_typed<S: Service, T: Debug + ZeroCopySend + ZeroIsValid + 'static>(
    ch: &mut Channel<S, T, ()>,
    fill: impl FnOnce(&mut T),
    header: impl FnOnce(&mut T) -> &mut msg::Header,
    extra: impl FnOnce(&mut T),
    at: Option<(u64, u64)>,
) -> Result<u64, PublishError> {
    let mut sample = ch.port.loan_uninit().map_err(|source| PublishError::Loan {
        service: ch.name.clone(),
        source,
    })?;
    // SAFETY: `T: ZeroIsValid` guarantees that all-zero bytes are a valid `T`; `write_bytes`
    // initialises the whole payload (padding included) in shared memory before
    // `assume_init`, so nothing uninitialised is ever read or sent.
    #[allow(unsafe_code)]
    let mut sample = unsafe {
        sample.payload_mut().as_mut_ptr().write_bytes(0, 1);
        sample.assume_init()
    };
    let sequence = ch.take_sequence();
    let payload = sample.payload_mut();
    fill(payload);
    extra(payload);
    stamp(header(payload), sequence, at);
    sample.send().map_err(|source| PublishError::Send {
        service: ch.name.clone(),
        source,
    })?;
    Ok(sequence)
}

/// The daemon's iceoryx2 publisher (see the module docs for services and semantics).
pub struct Publisher<S: Service = pooled::PooledIpc> {
    // Field order is drop order: ports before the node.
    masks: Vec<Channel<S, Mask, ()>>,
    freespace: Channel<S, Freespace, ()>,
    frames: Option<Vec<Channel<S, [u8], FrameHeader>>>,
    camera_ids: Vec<String>,
    camera_id_fields: Vec<[u8; msg::CAMERA_ID_LEN]>,
    node: Node<S>,
}

impl Publisher<pooled::PooledIpc> {
    /// Creates the daemon's node (signal handling disabled) and opens or creates every
    /// service, for inter-process use.
    ///
    /// # Errors
    /// [`PublishError::PermissionDenied`] when iceoryx2's files belong to another user;
    /// other variants name the node or service that failed.
    pub fn new(
        node_name: &str,
        camera_ids: &[String],
        cfg: &PublishConfig,
    ) -> Result<Self, PublishError> {
        Self::create(node_name, camera_ids, cfg)
    }
}

/// Detail of a permission error when the owner of iceoryx2's files is not known.
pub(crate) const FILES_OF_ANOTHER_USER: &str =
    "its files under /tmp/iceoryx2 and /dev/shm belong to another user";

/// Looks for the usual cause of an iceoryx2 access failure: its root directory (from the
/// iceoryx2 config, `/tmp/iceoryx2` by default) or the `nodes`/`services` directories in it
/// owned by another user. iceoryx2 itself reports that case at node creation only as an
/// unspecific `InternalError`, so this check is what turns it into a clear message.
/// Returns e.g. `"/tmp/iceoryx2 belongs to uid 0, this process runs as uid 65534"`.
pub fn foreign_owner() -> Option<String> {
    use std::os::unix::fs::MetadataExt;
    let root = std::path::PathBuf::from(Config::global_config().global.root_path().as_str());
    // SAFETY: geteuid(2) has no preconditions and cannot fail.
    #[allow(unsafe_code)]
    let uid = unsafe { libc::geteuid() };
    if uid == 0 {
        return None; // root may open anything
    }
    for dir in [root.clone(), root.join("nodes"), root.join("services")] {
        if let Ok(md) = std::fs::metadata(&dir) {
            if md.uid() != uid {
                return Some(format!(
                    "{} belongs to uid {}, this process runs as uid {uid}",
                    dir.display(),
                    md.uid()
                ));
            }
        }
    }
    None
}

fn node_error(node: &str, source: NodeCreationFailure) -> PublishError {
    let detail = foreign_owner();
    if source == NodeCreationFailure::InsufficientPermissions || detail.is_some() {
        PublishError::PermissionDenied {
            resource: Resource::Node,
            name: node.to_owned(),
            detail: detail.unwrap_or_else(|| FILES_OF_ANOTHER_USER.to_owned()),
        }
    } else {
        PublishError::Node {
            node: node.to_owned(),
            source,
        }
    }
}

fn service_name(name: &str) -> Result<ServiceName, PublishError> {
    ServiceName::new(name).map_err(|source| PublishError::InvalidName {
        what: "service",
        name: name.to_owned(),
        max_len: ServiceName::max_len(),
        source: Box::new(source),
    })
}

/// The most subscribers a config may give each service: every one costs shared memory for its
/// buffer and borrows in each publisher's pool.
pub const MAX_SUBSCRIBERS: usize = 64;

/// Checks, before anything is created, every iceoryx2 name a daemon with this node name,
/// cameras and publish settings would use, so a config that cannot be published is refused
/// when it is loaded (with its key), not when the daemon starts.
///
/// # Errors
/// [`PublishError::InvalidName`] (`what` = "node" or "service") or
/// [`PublishError::InvalidPrefix`].
pub fn check_names(
    node_name: &str,
    camera_ids: &[&str],
    cfg: &PublishConfig,
) -> Result<(), PublishError> {
    validate_prefix(&cfg.service_prefix)?;
    node_name_of(node_name)?;
    let prefix = &cfg.service_prefix;
    service_name(&msg::service::freespace_in(prefix))?;
    for id in camera_ids {
        service_name(&msg::service::mask_in(prefix, id))?;
        service_name(&msg::service::frame_in(prefix, id))?;
    }
    Ok(())
}

/// A node's name: not empty (iceoryx2 takes an empty one, but a daemon's node is looked for
/// by name), at most iceoryx2's length.
fn node_name_of(name: &str) -> Result<NodeName, PublishError> {
    let invalid = |source: Box<dyn std::error::Error + Send + Sync>| PublishError::InvalidName {
        what: "node",
        name: name.to_owned(),
        max_len: NodeName::max_len(),
        source,
    };
    if name.is_empty() {
        return Err(invalid("it is empty".into()));
    }
    if !is_printable_ascii(name) {
        return Err(invalid(
            "it must be printable ASCII (it is shown in logs, `listen` reports and errors)".into(),
        ));
    }
    NodeName::new(name).map_err(|e| invalid(Box::new(e)))
}

/// Letters, digits, punctuation and spaces: nothing that could forge a log line or hide in
/// one (a newline, an escape sequence, a right-to-left mark).
fn is_printable_ascii(s: &str) -> bool {
    s.bytes().all(|b| b == b' ' || b.is_ascii_graphic())
}

/// Longest service prefix: every name built from it fits iceoryx2's limits with room to spare
/// (services `<prefix>/<camera>/frame`, 255 characters; subscriber nodes such as
/// `<prefix>-listen`, 128).
pub const MAX_PREFIX_LEN: usize = 100;

/// Checks a service prefix (1..=[`MAX_PREFIX_LEN`] bytes of printable ASCII, no `/`).
pub fn validate_prefix(prefix: &str) -> Result<(), PublishError> {
    if prefix.is_empty()
        || prefix.len() > MAX_PREFIX_LEN
        || prefix.contains('/')
        || !is_printable_ascii(prefix)
    {
        return Err(PublishError::InvalidPrefix {
            prefix: prefix.to_owned(),
        });
    }
    Ok(())
}

impl<S: Service> Publisher<S> {
    /// [`Publisher::new`] for any iceoryx2 service backend (`local::Service` in tests).
    ///
    /// # Errors
    /// As [`Publisher::new`].
    pub fn create(
        node_name: &str,
        camera_ids: &[String],
        cfg: &PublishConfig,
    ) -> Result<Self, PublishError> {
        validate_prefix(&cfg.service_prefix)?;
        if camera_ids.len() > msg::MAX_CAMERAS {
            return Err(PublishError::TooManyCameras {
                count: camera_ids.len(),
            });
        }
        let name = node_name_of(node_name)?;
        let node = NodeBuilder::new()
            .name(&name)
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<S>()
            .map_err(|source| node_error(node_name, source))?;
        let prefix = &cfg.service_prefix;
        let max_subscribers = cfg.max_subscribers.max(1);

        let mut masks = Vec::with_capacity(camera_ids.len());
        for id in camera_ids {
            masks.push(open_typed::<S, Mask>(
                &node,
                msg::service::mask_in(prefix, id),
                max_subscribers,
            )?);
        }
        let freespace =
            open_typed::<S, Freespace>(&node, msg::service::freespace_in(prefix), max_subscribers)?;
        let frames = if cfg.frames {
            let mut v = Vec::with_capacity(camera_ids.len());
            for id in camera_ids {
                v.push(open_frame::<S>(&node, msg::service::frame_in(prefix, id))?);
            }
            Some(v)
        } else {
            None
        };
        tracing::debug!(
            node = node_name,
            prefix = %prefix,
            cameras = camera_ids.len(),
            frames = cfg.frames,
            "iceoryx2 publisher ready"
        );
        Ok(Self {
            masks,
            freespace,
            frames,
            camera_id_fields: camera_ids
                .iter()
                .map(|id| msg::encode_camera_id(id))
                .collect(),
            camera_ids: camera_ids.to_vec(),
            node,
        })
    }

    /// Publishes camera `camera`'s mask. `fill` writes into the loaned, zeroed sample; the
    /// publisher then sets version, sequence, publish times, `camera_index` and `camera_id`.
    /// Returns the sequence number. Never blocks on subscribers.
    ///
    /// # Errors
    /// [`PublishError::NoSuchCamera`], or iceoryx2 loan/send failures naming the service.
    pub fn publish_mask(
        &mut self,
        camera: usize,
        fill: impl FnOnce(&mut Mask),
    ) -> Result<u64, PublishError> {
        self.publish_mask_at(camera, None, fill)
    }

    /// [`Publisher::publish_mask`] with the publish times `at` (monotonic, realtime) instead
    /// of now: the daemon stamps the instant it judged the result fresh, so an OK mask is
    /// never older than its camera's timeout at its own publish time.
    ///
    /// # Errors
    /// As [`Publisher::publish_mask`].
    pub fn publish_mask_at(
        &mut self,
        camera: usize,
        at: Option<(u64, u64)>,
        fill: impl FnOnce(&mut Mask),
    ) -> Result<u64, PublishError> {
        let count = self.masks.len();
        let id = *self
            .camera_id_fields
            .get(camera)
            .ok_or(PublishError::NoSuchCamera { camera, count })?;
        let ch = &mut self.masks[camera];
        send_typed(
            ch,
            fill,
            |m| &mut m.header,
            |m| {
                m.header.camera_index = camera as u32;
                m.camera_id = id;
            },
            at,
        )
    }

    /// Publishes the fused freespace. `fill` writes into the loaned, zeroed sample (note:
    /// zero is not UNKNOWN's NaN — fill every bin you declare in `bin_count`; use
    /// [`fill_unknown`] for the rest). The publisher sets version, sequence, publish times
    /// and `camera_index = u32::MAX`. Returns the sequence number.
    ///
    /// # Errors
    /// iceoryx2 loan/send failures naming the service.
    pub fn publish_freespace(
        &mut self,
        fill: impl FnOnce(&mut Freespace),
    ) -> Result<u64, PublishError> {
        self.publish_freespace_at(None, fill)
    }

    /// [`Publisher::publish_freespace`] with the publish times `at` (monotonic, realtime)
    /// instead of now: the daemon stamps the instant it judged each camera's freshness, so
    /// no camera in the message is older than its timeout at the message's own publish time.
    ///
    /// # Errors
    /// As [`Publisher::publish_freespace`].
    pub fn publish_freespace_at(
        &mut self,
        at: Option<(u64, u64)>,
        fill: impl FnOnce(&mut Freespace),
    ) -> Result<u64, PublishError> {
        send_typed(
            &mut self.freespace,
            fill,
            |f| &mut f.header,
            |f| f.header.camera_index = u32::MAX,
            at,
        )
    }

    /// Publishes an RGB8 frame of camera `camera` on `<prefix>/<camera>/frame`. `rgb` must be
    /// `height * stride` bytes. The bytes are copied once into shared memory (a capture
    /// backend that wrote straight into a loan would save that copy; none does yet).
    /// The publisher sets the header's version, sequence, publish times, `camera_index`,
    /// `camera_id`.
    ///
    /// # Errors
    /// [`PublishError::FramesDisabled`], [`PublishError::FrameSize`],
    /// [`PublishError::NoSuchCamera`], iceoryx2 failures.
    pub fn publish_frame(
        &mut self,
        camera: usize,
        mut header: FrameHeader,
        rgb: &[u8],
    ) -> Result<u64, PublishError> {
        let count = self.masks.len();
        let frames = self.frames.as_mut().ok_or(PublishError::FramesDisabled)?;
        let ch = frames
            .get_mut(camera)
            .ok_or(PublishError::NoSuchCamera { camera, count })?;
        let want = header.height as usize * header.stride as usize;
        if rgb.len() != want || (header.stride as usize) < header.width as usize * 3 {
            return Err(PublishError::FrameSize {
                camera: self.camera_ids[camera].clone(),
                width: header.width,
                height: header.height,
                stride: header.stride,
                want,
                got: rgb.len(),
            });
        }
        let sample = ch
            .port
            .loan_slice_uninit(rgb.len())
            .map_err(|source| PublishError::Loan {
                service: ch.name.clone(),
                source,
            })?;
        let mut sample = sample.write_from_slice(rgb);
        let sequence = ch.take_sequence();
        header.header.camera_index = camera as u32;
        header.camera_id = self.camera_id_fields[camera];
        stamp(&mut header.header, sequence, None);
        *sample.user_header_mut() = header;
        sample.send().map_err(|source| PublishError::Send {
            service: ch.name.clone(),
            source,
        })?;
        Ok(sequence)
    }

    /// Connects subscribers that appeared since the last publish and hands each its history
    /// (the latest sample). iceoryx2 does this on every publish anyway; call it periodically
    /// (from the sink's `tick`, ≥ 10 Hz) so a controller that connects while no frames flow —
    /// a camera down, the daemon starting — still gets the latest sample at once.
    ///
    /// # Errors
    /// The first service whose connections could not all be updated.
    pub fn update_connections(&mut self) -> Result<(), PublishError> {
        let mut first_err = None;
        let mut check = |name: &str, r: Result<(), ConnectionFailure>| {
            if let Err(source) = r {
                first_err.get_or_insert(PublishError::Connections {
                    service: name.to_owned(),
                    source,
                });
            }
        };
        for c in &self.masks {
            check(&c.name, c.port.update_connections());
        }
        check(
            &self.freespace.name,
            self.freespace.port.update_connections(),
        );
        for c in self.frames.iter().flatten() {
            check(&c.name, c.port.update_connections());
        }
        first_err.map_or(Ok(()), Err)
    }

    /// Subscribers currently connected to the freespace service (for stats lines).
    pub fn freespace_subscribers(&self) -> usize {
        self.freespace
            .factory
            .dynamic_config()
            .number_of_subscribers()
    }

    /// Subscribers currently connected to camera `camera`'s mask service.
    pub fn mask_subscribers(&self, camera: usize) -> usize {
        self.masks
            .get(camera)
            .map_or(0, |c| c.factory.dynamic_config().number_of_subscribers())
    }

    /// The iceoryx2 node (its id appears in every sample's iceoryx2 header).
    pub fn node(&self) -> &Node<S> {
        &self.node
    }
}

/// Sets bins `from..MAX_BINS` to UNKNOWN with NaN range and near limit (REP 117).
pub fn fill_unknown(f: &mut Freespace, from: usize) {
    for i in from.min(msg::MAX_BINS)..msg::MAX_BINS {
        f.ranges[i] = f32::NAN;
        f.near_limits[i] = f32::NAN;
        f.kinds[i] = msg::bin_kind::UNKNOWN;
    }
}

fn map_service_err(name: &str, source: PublishSubscribeOpenOrCreateError) -> PublishError {
    let detail = foreign_owner();
    if is_permission(&source) || detail.is_some() {
        PublishError::PermissionDenied {
            resource: Resource::Service,
            name: name.to_owned(),
            detail: detail.unwrap_or_else(|| FILES_OF_ANOTHER_USER.to_owned()),
        }
    } else {
        PublishError::Service {
            service: name.to_owned(),
            source,
        }
    }
}

fn open_typed<S: Service, T: Debug + ZeroCopySend + 'static>(
    node: &Node<S>,
    name: String,
    max_subscribers: usize,
) -> Result<Channel<S, T, ()>, PublishError> {
    let service = service_name(&name)?;
    let builder = |subscribers: usize| {
        node.service_builder(&service)
            .publish_subscribe::<T>()
            .history_size(HISTORY_SIZE)
            .subscriber_max_buffer_size(SUBSCRIBER_BUFFER)
            .subscriber_max_borrowed_samples(SUBSCRIBER_BORROWED)
            .enable_safe_overflow(true)
            .max_publishers(MAX_PUBLISHERS)
            .max_subscribers(subscribers)
            .max_nodes(max_nodes(subscribers))
    };
    let factory = match builder(max_subscribers).open_or_create() {
        Ok(f) => f,
        // The service outlived an earlier grassd with a smaller `max-subscribers` (its
        // subscribers keep it): it cannot grow, and refusing to start would leave the mower
        // blind until every controller restarts. So publish on it as it is, and say so.
        Err(PublishSubscribeOpenOrCreateError::PublishSubscribeOpenError(
            PublishSubscribeOpenError::DoesNotSupportRequestedAmountOfSubscribers
            | PublishSubscribeOpenError::DoesNotSupportRequestedAmountOfNodes,
        )) => match builder(1).open() {
            Ok(f) => {
                tracing::warn!(
                    service = name,
                    max_subscribers = f.static_config().max_subscribers(),
                    configured = max_subscribers,
                    "the service was created by an earlier grassd with room for fewer \
                     subscribers, and subscribers attached to it keep it: publishing on it as \
                     it is; the new max-subscribers takes effect at the next start after every \
                     subscriber has detached"
                );
                f
            }
            // Its last subscriber left in between: it is gone, so it is made as configured.
            Err(PublishSubscribeOpenError::DoesNotExist) => builder(max_subscribers)
                .open_or_create()
                .map_err(|e| map_service_err(&name, e))?,
            Err(e) => {
                return Err(map_service_err(
                    &name,
                    PublishSubscribeOpenOrCreateError::PublishSubscribeOpenError(e),
                ))
            }
        },
        Err(e) => return Err(map_service_err(&name, e)),
    };
    refuse_if_published(&factory, &name)?;
    let port = factory
        .publisher_builder()
        .max_loaned_samples(1)
        .create()
        .map_err(|source| PublishError::Port {
            service: name.clone(),
            source,
        })?;
    Ok(Channel {
        name,
        factory,
        port,
        next_sequence: 0,
    })
}

fn open_frame<S: Service>(
    node: &Node<S>,
    name: String,
) -> Result<Channel<S, [u8], FrameHeader>, PublishError> {
    let factory = node
        .service_builder(&service_name(&name)?)
        .publish_subscribe::<[u8]>()
        .user_header::<FrameHeader>()
        .history_size(HISTORY_SIZE)
        .subscriber_max_buffer_size(1)
        .subscriber_max_borrowed_samples(1)
        .enable_safe_overflow(true)
        .max_publishers(MAX_PUBLISHERS)
        .max_subscribers(FRAME_MAX_SUBSCRIBERS)
        .max_nodes(MAX_NODES)
        .open_or_create()
        .map_err(|e| map_service_err(&name, e))?;
    refuse_if_published(&factory, &name)?;
    let port = factory
        .publisher_builder()
        .max_loaned_samples(1)
        .initial_max_slice_len(FRAME_INITIAL_BYTES)
        .allocation_strategy(AllocationStrategy::PowerOfTwo)
        .create()
        .map_err(|source| PublishError::Port {
            service: name.clone(),
            source,
        })?;
    Ok(Channel {
        name,
        factory,
        port,
        next_sequence: 0,
    })
}

/// Refuses a service that a live process already publishes on: two daemons would interleave
/// their samples (a mower daemon and a demo, say) and a controller could not tell them apart.
/// A dead predecessor's publisher is allowed (its slot is why `MAX_PUBLISHERS` is 2) and
/// reported.
fn refuse_if_published<
    S: Service,
    P: Debug + IceoryxSend + ?Sized + 'static,
    U: Debug + ZeroCopySend,
>(
    factory: &PubSubFactory<S, P, U>,
    name: &str,
) -> Result<(), PublishError> {
    let mut publisher_nodes = Vec::new();
    factory.dynamic_config().list_publishers(|p| {
        publisher_nodes.push(p.node_id);
        CallbackProgression::Continue
    });
    if publisher_nodes.is_empty() {
        return Ok(());
    }
    let mut live = None;
    // A failure to list the nodes leaves `live` empty: the warning below still tells.
    let _ = factory.nodes(|n| {
        if let NodeState::Alive(view) = &n {
            if publisher_nodes.contains(view.id()) {
                let pid = view
                    .id()
                    .pid::<S>()
                    .map_or_else(|_| "unknown".to_owned(), |p| p.value().to_string());
                live = Some(match view.details() {
                    Some(d) => format!("{:?}, pid {pid}", d.name().as_str()),
                    None => format!("pid {pid}"),
                });
                return CallbackProgression::Stop;
            }
        }
        CallbackProgression::Continue
    });
    if let Some(node) = live {
        return Err(PublishError::AlreadyPublished {
            service: name.to_owned(),
            node,
        });
    }
    tracing::warn!(
        service = name,
        publishers = publisher_nodes.len(),
        "a publisher of a process that is gone is still attached to this service (a grassd \
         that was killed); publishing beside it"
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use iceoryx2::prelude::local;
    use std::sync::atomic::{AtomicU32, Ordering};

    fn unique_prefix() -> String {
        static N: AtomicU32 = AtomicU32::new(0);
        format!(
            "grassd-unit-{}-{}",
            std::process::id(),
            N.fetch_add(1, Ordering::Relaxed)
        )
    }

    fn cfg(prefix: &str) -> PublishConfig {
        PublishConfig {
            service_prefix: prefix.to_owned(),
            ..PublishConfig::default()
        }
    }

    #[test]
    fn the_default_publisher_is_send_so_the_sink_thread_can_own_it() {
        fn assert_send<T: Send>() {}
        assert_send::<Publisher>();
    }

    #[test]
    fn publish_config_parses_kebab_case_toml_and_rejects_unknown_keys() {
        let c: PublishConfig =
            toml::from_str("frames = true\nservice-prefix = \"x\"\nmax-subscribers = 3\n").unwrap();
        assert_eq!(
            c,
            PublishConfig {
                frames: true,
                service_prefix: "x".into(),
                max_subscribers: 3
            }
        );
        assert_eq!(
            toml::from_str::<PublishConfig>("").unwrap(),
            PublishConfig::default()
        );
        assert!(toml::from_str::<PublishConfig>("frame = true").is_err());
    }

    /// Every subscriber `max-subscribers` allows can attach, each from a node of its own (a
    /// process in the field): the service admits as many nodes (it admitted 32 whatever the
    /// setting, so 64 subscribers from 64 processes could not all attach).
    #[test]
    fn as_many_subscriber_nodes_as_max_subscribers_allows_can_attach() {
        let prefix = unique_prefix();
        let n = MAX_SUBSCRIBERS;
        let config = PublishConfig {
            max_subscribers: n,
            ..cfg(&prefix)
        };
        let _p =
            Publisher::<local::Service>::create("pub", &["front".to_string()], &config).unwrap();
        let name = ServiceName::new(&msg::service::freespace_in(&prefix)).unwrap();
        let mut held = Vec::new();
        for i in 0..n {
            let node = NodeBuilder::new().create::<local::Service>().unwrap();
            let svc = node
                .service_builder(&name)
                .publish_subscribe::<Freespace>()
                .open()
                .unwrap_or_else(|e| panic!("node {i} of {n}: {e:?}"));
            let sub = svc.subscriber_builder().create().unwrap();
            held.push((node, svc, sub));
        }
        assert_eq!(held.len(), n);
    }

    /// A restart with a larger `max-subscribers` while a controller still holds the services
    /// from before publishes on them as they are (a warning says so), rather than failing to
    /// start and leaving the mower blind until every subscriber restarts.
    #[test]
    fn a_restart_with_more_subscribers_publishes_on_the_services_its_subscribers_kept() {
        let prefix = unique_prefix();
        let cams = ["front".to_string()];
        let small = PublishConfig {
            max_subscribers: 2,
            ..cfg(&prefix)
        };
        let first = Publisher::<local::Service>::create("pub", &cams, &small).unwrap();
        let node = NodeBuilder::new().create::<local::Service>().unwrap();
        let name = ServiceName::new(&msg::service::freespace_in(&prefix)).unwrap();
        let svc = node
            .service_builder(&name)
            .publish_subscribe::<Freespace>()
            .open()
            .unwrap();
        let sub = svc.subscriber_builder().create().unwrap();
        drop(first);
        let large = PublishConfig {
            max_subscribers: 6,
            ..cfg(&prefix)
        };
        let mut second = Publisher::<local::Service>::create("pub", &cams, &large)
            .unwrap_or_else(|e| panic!("{}", crate::error_with_causes(&e)));
        assert_eq!(svc.static_config().max_subscribers(), 2);
        second
            .publish_freespace(|f| f.bin_count = 1)
            .expect("published");
        assert!(
            sub.receive().unwrap().is_some(),
            "the kept subscriber receives"
        );
    }

    #[test]
    fn a_bad_prefix_or_too_many_cameras_is_refused_with_the_reason() {
        let e = Publisher::<local::Service>::create("n", &[], &cfg("a/b"))
            .err()
            .unwrap();
        assert!(e.to_string().contains("\"a/b\""), "{e}");
        let ids: Vec<String> = (0..=msg::MAX_CAMERAS).map(|i| format!("c{i}")).collect();
        let e = Publisher::<local::Service>::create("n", &ids, &cfg(&unique_prefix()))
            .err()
            .unwrap();
        assert!(
            matches!(e, PublishError::TooManyCameras { count: 17 }),
            "{e}"
        );
    }

    #[test]
    fn publisher_fills_version_sequence_times_and_camera_fields() {
        let prefix = unique_prefix();
        let cams = vec!["front".to_string(), "rear".to_string()];
        let mut p = Publisher::<local::Service>::create("pub", &cams, &cfg(&prefix)).unwrap();
        let node = NodeBuilder::new().create::<local::Service>().unwrap();
        let svc = node
            .service_builder(&ServiceName::new(&msg::service::mask_in(&prefix, "rear")).unwrap())
            .publish_subscribe::<Mask>()
            .open()
            .unwrap();
        let sub = svc.subscriber_builder().create().unwrap();
        let before = crate::frame::monotonic_ns();
        for k in 0..3u8 {
            let seq = p
                .publish_mask(1, |m| {
                    m.cols = 2;
                    m.rows = 1;
                    m.votes[0] = k;
                    m.header.capture_monotonic_ns = 7;
                })
                .unwrap();
            assert_eq!(seq, u64::from(k));
        }
        // Buffer of 2, latest wins: sequence 0 was overwritten.
        let mut got = Vec::new();
        while let Some(s) = sub.receive().unwrap() {
            got.push(*s.payload());
        }
        assert_eq!(
            got.iter().map(|m| m.header.sequence).collect::<Vec<_>>(),
            [1, 2]
        );
        let m = got[1];
        assert_eq!(m.header.version, msg::FORMAT_VERSION);
        assert_eq!(m.header.camera_index, 1);
        assert_eq!(msg::decode_camera_id(&m.camera_id), "rear");
        assert_eq!(m.header.capture_monotonic_ns, 7);
        assert!(m.header.publish_monotonic_ns >= before);
        assert!(m.header.publish_realtime_ns > 0);
        assert_eq!(m.votes[0], 2);
        assert!(m.votes[1..].iter().all(|&v| v == 0), "loan was not zeroed");
        assert!(matches!(
            p.publish_mask(2, |_| {}),
            Err(PublishError::NoSuchCamera {
                camera: 2,
                count: 2
            })
        ));
        assert!(matches!(
            p.publish_frame(0, FrameHeader::default(), &[]),
            Err(PublishError::FramesDisabled)
        ));
    }

    #[test]
    fn frames_go_out_with_their_header_and_wrong_sizes_are_refused() {
        let prefix = unique_prefix();
        let cams = vec!["c".to_string()];
        let c = PublishConfig {
            frames: true,
            ..cfg(&prefix)
        };
        let mut p = Publisher::<local::Service>::create("pub", &cams, &c).unwrap();
        let node = NodeBuilder::new().create::<local::Service>().unwrap();
        let svc = node
            .service_builder(&ServiceName::new(&msg::service::frame_in(&prefix, "c")).unwrap())
            .publish_subscribe::<[u8]>()
            .user_header::<FrameHeader>()
            .open()
            .unwrap();
        let sub = svc.subscriber_builder().create().unwrap();
        let hdr = FrameHeader {
            width: 4,
            height: 2,
            stride: 12,
            ..FrameHeader::default()
        };
        let rgb: Vec<u8> = (0..24).collect();
        assert_eq!(p.publish_frame(0, hdr, &rgb).unwrap(), 0);
        let e = p.publish_frame(0, hdr, &rgb[..23]).unwrap_err();
        assert!(
            matches!(
                e,
                PublishError::FrameSize {
                    want: 24,
                    got: 23,
                    ..
                }
            ),
            "{e}"
        );
        let s = sub.receive().unwrap().unwrap();
        assert_eq!(s.payload(), &rgb[..]);
        assert_eq!(s.user_header().width, 4);
        assert_eq!(s.user_header().header.version, msg::FORMAT_VERSION);
        assert_eq!(msg::decode_camera_id(&s.user_header().camera_id), "c");
    }
}
