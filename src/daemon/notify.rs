//! The systemd notification protocol (`sd_notify(3)`), as the daemon uses it.
//!
//! Why not simply call `sd_notify::notify` everywhere: that opens a socket and builds a
//! `String` on every call, and the watchdog ping is sent from the publishing path, which must
//! not allocate per frame. [`Notifier`] connects one datagram socket to `$NOTIFY_SOCKET` once
//! (filesystem path or `@abstract` name, as systemd documents), sends pre-built byte strings for
//! `READY=1` / `WATCHDOG=1` / `STOPPING=1`, and formats `STATUS=` into a reused buffer. It is
//! built from explicit parts ([`Notifier::from_parts`]) so tests can point it at a socket they
//! own; [`Notifier::from_env`] reads the real environment. Without `$NOTIFY_SOCKET` every call
//! is a cheap no-op, so the daemon code never asks "am I under systemd?".
//!
//! [`Watchdog`] decides *when* to ping: only when a fresh result was actually published and at
//! most twice per `WATCHDOG_USEC` (systemd's recommendation is half the interval). A pipeline
//! that stops publishing therefore stops pinging and systemd restarts it; nothing else in the
//! daemon may ping.
//!
//! Send failures (socket gone, buffer full) are logged once at WARN and otherwise ignored:
//! systemd's own watchdog is the consequence if they persist.

use std::ffi::{OsStr, OsString};
use std::fmt::Write as _;
use std::os::unix::net::UnixDatagram;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

/// Connection to the service manager's notification socket.
#[derive(Debug)]
pub struct Notifier {
    sock: Option<UnixDatagram>,
    watchdog: Option<Duration>,
    status: String,
    warned: AtomicBool,
}

impl Notifier {
    /// From the process environment (`NOTIFY_SOCKET`, `WATCHDOG_USEC`, `WATCHDOG_PID`).
    pub fn from_env() -> Notifier {
        let socket: Option<OsString> = std::env::var_os("NOTIFY_SOCKET");
        let usec = std::env::var("WATCHDOG_USEC").ok();
        let pid = std::env::var("WATCHDOG_PID").ok();
        Self::from_parts(
            socket.as_deref(),
            usec.as_deref(),
            pid.as_deref(),
            std::process::id(),
        )
    }

    /// From explicit values: the socket address (path, or `@name` for an abstract socket), the
    /// watchdog interval in µs, and the pid the watchdog is meant for (`WATCHDOG_PID`; when set
    /// and not `own_pid` the watchdog is someone else's and stays off).
    pub fn from_parts(
        socket: Option<&OsStr>,
        watchdog_usec: Option<&str>,
        watchdog_pid: Option<&str>,
        own_pid: u32,
    ) -> Notifier {
        let sock = socket.and_then(|addr| match connect(addr) {
            Ok(s) => Some(s),
            Err(e) => {
                tracing::warn!(error = &e as &dyn std::error::Error, socket = ?addr, "cannot connect to NOTIFY_SOCKET; systemd notifications disabled");
                None
            }
        });
        let pid_ok = watchdog_pid.is_none_or(|p| p.trim().parse::<u32>().ok() == Some(own_pid));
        let watchdog = watchdog_usec
            .and_then(|u| u.trim().parse::<u64>().ok())
            .filter(|&u| u > 0 && pid_ok)
            .map(Duration::from_micros);
        Notifier {
            sock,
            watchdog,
            status: String::with_capacity(512),
            warned: AtomicBool::new(false),
        }
    }

    /// A notifier that sends nothing.
    pub fn disabled() -> Notifier {
        Notifier {
            sock: None,
            watchdog: None,
            status: String::new(),
            warned: AtomicBool::new(false),
        }
    }

    /// True when connected to a notification socket.
    pub fn enabled(&self) -> bool {
        self.sock.is_some()
    }

    /// The watchdog interval systemd asked for (`WatchdogSec=`), if any.
    pub fn watchdog_interval(&self) -> Option<Duration> {
        self.watchdog
    }

    /// `READY=1`: startup finished (every camera delivered a frame or was declared down).
    pub fn ready(&self) {
        self.send(b"READY=1\n");
    }

    /// `WATCHDOG=1`. Call it through [`Watchdog`], not directly.
    pub fn watchdog_ping(&self) {
        self.send(b"WATCHDOG=1\n");
    }

    /// `STOPPING=1`: shutdown began.
    pub fn stopping(&self) {
        self.send(b"STOPPING=1\n");
    }

    /// `STATUS=<text>` (one line, shown by `systemctl status`). Formats into a reused buffer.
    pub fn status(&mut self, text: std::fmt::Arguments<'_>) {
        if self.sock.is_none() {
            return;
        }
        let mut buf = std::mem::take(&mut self.status);
        buf.clear();
        buf.push_str("STATUS=");
        let _ = buf.write_fmt(text);
        // A status is one line: newlines would start new assignments.
        let mut cleaned: String = std::mem::take(&mut buf);
        if cleaned[7..].contains('\n') {
            cleaned = cleaned.replace('\n', " ");
        }
        cleaned.push('\n');
        self.send(cleaned.as_bytes());
        self.status = cleaned;
    }

    fn send(&self, msg: &[u8]) {
        let Some(sock) = &self.sock else { return };
        if let Err(e) = sock.send(msg) {
            if !self.warned.swap(true, Ordering::Relaxed) {
                tracing::warn!(
                    error = &e as &dyn std::error::Error,
                    "sending to NOTIFY_SOCKET failed (further failures not logged)"
                );
            }
        }
    }
}

fn connect(addr: &OsStr) -> std::io::Result<UnixDatagram> {
    let sock = UnixDatagram::unbound()?;
    let bytes = std::os::unix::ffi::OsStrExt::as_bytes(addr);
    if let Some(name) = bytes.strip_prefix(b"@") {
        #[cfg(target_os = "linux")]
        {
            use std::os::linux::net::SocketAddrExt;
            let sa = std::os::unix::net::SocketAddr::from_abstract_name(name)?;
            sock.connect_addr(&sa)?;
        }
        #[cfg(not(target_os = "linux"))]
        {
            let _ = name;
            return Err(std::io::Error::new(
                std::io::ErrorKind::Unsupported,
                "abstract sockets need Linux",
            ));
        }
    } else {
        sock.connect(addr)?;
    }
    sock.set_nonblocking(true)?;
    Ok(sock)
}

/// Decides when the publishing path pings the systemd watchdog.
#[derive(Debug, Clone, Copy)]
pub struct Watchdog {
    /// Minimum time between pings (half of `WATCHDOG_USEC`), ns; `None` = no watchdog.
    period_ns: Option<u64>,
    last_ping_ns: Option<u64>,
}

impl Watchdog {
    /// For systemd's interval (from [`Notifier::watchdog_interval`]).
    pub fn new(interval: Option<Duration>) -> Watchdog {
        Watchdog {
            period_ns: interval.map(|d| (d.as_nanos() / 2) as u64),
            last_ping_ns: None,
        }
    }

    /// Call when a fresh result was published at `now_ns` (CLOCK_MONOTONIC); pings when due.
    /// Returns true when it pinged.
    pub fn on_published(&mut self, now_ns: u64, notifier: &Notifier) -> bool {
        let Some(period) = self.period_ns else {
            return false;
        };
        let due = self
            .last_ping_ns
            .is_none_or(|last| now_ns.saturating_sub(last) >= period);
        if due {
            notifier.watchdog_ping();
            self.last_ping_ns = Some(now_ns);
        }
        due
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn socket_pair() -> (tempfile::TempDir, UnixDatagram, std::path::PathBuf) {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("notify.sock");
        let server = UnixDatagram::bind(&path).unwrap();
        server
            .set_read_timeout(Some(Duration::from_secs(5)))
            .unwrap();
        (dir, server, path)
    }

    fn recv(server: &UnixDatagram) -> String {
        let mut buf = [0u8; 1024];
        let n = server.recv(&mut buf).unwrap();
        String::from_utf8_lossy(&buf[..n]).into_owned()
    }

    #[test]
    fn ready_status_and_watchdog_reach_the_socket() {
        let (_dir, server, path) = socket_pair();
        let mut n = Notifier::from_parts(Some(path.as_os_str()), Some("2000000"), None, 1);
        assert_eq!(n.watchdog_interval(), Some(Duration::from_secs(2)));
        n.ready();
        assert_eq!(recv(&server), "READY=1\n");
        n.status(format_args!("6 cameras, {} fps\nsecond line", 60));
        assert_eq!(recv(&server), "STATUS=6 cameras, 60 fps second line\n");
        let mut wd = Watchdog::new(n.watchdog_interval());
        assert!(wd.on_published(0, &n));
        assert_eq!(recv(&server), "WATCHDOG=1\n");
        assert!(
            !wd.on_published(500_000_000, &n),
            "pinged again before half the interval"
        );
        assert!(wd.on_published(1_000_000_000, &n));
        assert_eq!(recv(&server), "WATCHDOG=1\n");
    }

    #[test]
    fn a_watchdog_meant_for_another_pid_stays_off() {
        let n = Notifier::from_parts(None, Some("1000000"), Some("4242"), 1);
        assert_eq!(n.watchdog_interval(), None);
        let n = Notifier::from_parts(None, Some("1000000"), Some("1"), 1);
        assert_eq!(n.watchdog_interval(), Some(Duration::from_secs(1)));
    }

    #[test]
    fn without_a_socket_every_call_is_a_no_op() {
        let mut n = Notifier::from_parts(None, None, None, 1);
        assert!(!n.enabled());
        n.ready();
        n.status(format_args!("x"));
        let mut wd = Watchdog::new(None);
        assert!(!wd.on_published(0, &n));
    }

    #[test]
    fn an_abstract_socket_name_is_supported() {
        let name = format!("grassd-test-{}", std::process::id());
        use std::os::linux::net::SocketAddrExt;
        let sa = std::os::unix::net::SocketAddr::from_abstract_name(name.as_bytes()).unwrap();
        let server = UnixDatagram::bind_addr(&sa).unwrap();
        server
            .set_read_timeout(Some(Duration::from_secs(5)))
            .unwrap();
        let addr = OsString::from(format!("@{name}"));
        let n = Notifier::from_parts(Some(&addr), None, None, 1);
        n.ready();
        assert_eq!(recv(&server), "READY=1\n");
    }
}
