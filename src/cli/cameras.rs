//! `grassd cameras`: what every backend built into this binary can see, so a person setting up
//! a mower finds the device path / address / GUID to put in the config.
//!
//! Each backend gets a section that says either what it found, that it found nothing, or that it
//! was not built (with the cargo feature that builds it). Aravis discovery broadcasts GigE
//! Vision discovery packets on every interface: `--no-gige` skips it on networks where that is
//! unwelcome, and tests run this command inside a private network namespace.

use std::fmt::Write as _;

#[derive(Debug, clap::Args)]
pub struct CamerasArgs {
    /// Skip Aravis (GigE Vision / USB3 Vision) discovery, which broadcasts on every interface.
    #[arg(long)]
    pub no_gige: bool,
}

pub fn run(args: CamerasArgs) -> anyhow::Result<()> {
    let mut out = String::new();
    let _ = writeln!(
        out,
        "replay: always built (configure `backend = \"replay\"` with dir/images/raw)"
    );
    v4l2_section(&mut out);
    aravis_section(&mut out, args.no_gige);
    dc1394_section(&mut out);
    print!("{out}");
    Ok(())
}

#[cfg(all(feature = "v4l2", target_os = "linux"))]
fn v4l2_section(out: &mut String) {
    let devs = crate::capture::v4l2::list_devices();
    if devs.is_empty() {
        let _ = writeln!(out, "V4L2: no capture devices found (/dev/video*)");
        return;
    }
    let _ = writeln!(out, "V4L2: {} device(s)", devs.len());
    for d in devs {
        let _ = writeln!(
            out,
            "  {}  {} (driver {}, bus {})",
            d.path.display(),
            d.name,
            d.driver,
            d.bus
        );
        for (fourcc, ok, sizes) in d.formats {
            let note = if ok {
                ""
            } else {
                "  [not convertible by grassd]"
            };
            let _ = writeln!(out, "    {fourcc}{note}");
            for s in sizes {
                let _ = writeln!(out, "      {s}");
            }
        }
    }
}

#[cfg(not(all(feature = "v4l2", target_os = "linux")))]
fn v4l2_section(out: &mut String) {
    let _ = writeln!(out, "V4L2: not built (rebuild with `--features v4l2`)");
}

#[cfg(feature = "aravis")]
fn aravis_section(out: &mut String, skip: bool) {
    if skip {
        let _ = writeln!(out, "Aravis: discovery skipped (--no-gige)");
        return;
    }
    match crate::capture::aravis::list_devices() {
        None => {
            let _ = writeln!(
                out,
                "Aravis: cannot initialise (already initialised elsewhere)"
            );
        }
        Some(list) if list.is_empty() => {
            let _ = writeln!(out, "Aravis: no GigE Vision / USB3 Vision cameras found");
        }
        Some(list) => {
            let _ = writeln!(out, "Aravis: {} camera(s)", list.len());
            for d in list {
                let _ = writeln!(
                    out,
                    "  {}  {} {} ({}, address {})",
                    d.id, d.vendor, d.model, d.protocol, d.address
                );
            }
        }
    }
}

#[cfg(not(feature = "aravis"))]
fn aravis_section(out: &mut String, _skip: bool) {
    let _ = writeln!(out, "Aravis: not built (rebuild with `--features aravis`)");
}

#[cfg(feature = "dc1394")]
fn dc1394_section(out: &mut String) {
    match crate::capture::dc1394::list_cameras() {
        Err(why) => {
            let _ = writeln!(out, "FireWire (libdc1394): no cameras found: {why}");
        }
        Ok(list) if list.is_empty() => {
            let _ = writeln!(out, "FireWire (libdc1394): no cameras found");
        }
        Ok(list) => {
            let _ = writeln!(out, "FireWire (libdc1394): {} camera(s)", list.len());
            for (guid, vendor, model) in list {
                let _ = writeln!(out, "  guid = \"{guid:#018x}\"  {vendor} {model}");
            }
        }
    }
}

#[cfg(not(feature = "dc1394"))]
fn dc1394_section(out: &mut String) {
    let _ = writeln!(
        out,
        "FireWire (libdc1394): not built (rebuild with `--features dc1394`)"
    );
}
