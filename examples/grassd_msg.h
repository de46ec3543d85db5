/*
 * grassd's message contract for C and C++ subscribers: the mirror of `src/msg/mod.rs`.
 *
 * Use it with iceoryx2's C or C++ bindings (built from the iceoryx2 repository at the same
 * version as grassd's crate, 0.10.0). iceoryx2 matches a payload by type name, size and
 * alignment only, never by field layout, so this header pins every offset with static
 * asserts, and grassd's test suite compiles it as C and as C++ and compares each offset with
 * the Rust definitions (tests/publish.rs, `the_c_header_mirrors_the_rust_message_layout`).
 *
 * Services (the default prefix is "grassd"; a daemon may be configured with another):
 *   <prefix>/freespace       payload grassd_freespace   type name "grassd::msg::Freespace"
 *   <prefix>/<camera>/mask   payload grassd_mask        type name "grassd::msg::Mask"
 *   <prefix>/<camera>/frame  payload uint8_t slice ("u8", dynamic size) with user header
 *                            grassd_frame_header, type name "grassd::msg::FrameHeader"
 * In C, give the type name, sizeof and alignof to the service builder's payload type details
 * (iox2_service_builder_pub_sub_set_payload_type_details). In C++, use grassd::Freespace,
 * grassd::Mask and grassd::FrameHeader below: they carry IOX2_TYPE_NAME.
 *
 * Before you use a message (the safety rule: anything not verified as grass is an obstacle):
 *  1. refuse a header.version other than GRASSD_FORMAT_VERSION;
 *  2. compute its age as your CLOCK_MONOTONIC minus header.capture_monotonic_ns; a message
 *     older than your deadline is no message at all (for the freespace the capture time is
 *     the oldest contributing camera's, so no known bin is older than that);
 *  3. check header.flags and each bin's kind: UNKNOWN bins have a NaN range; do not drive
 *     there, nor nearer than a bin's near limit (the rig cannot see that ground).
 * Units: metres, radians counter-clockwise from +x (x forward, y left, REP 103), nanoseconds.
 */
#ifndef GRASSD_MSG_H
#define GRASSD_MSG_H

#include <stddef.h>
#include <stdint.h>

/* Bumped on every incompatible change to any message here. */
#define GRASSD_FORMAT_VERSION 1u
/* Most cameras a rig may have (one bit each in header.camera_mask). */
#define GRASSD_MAX_CAMERAS 16
/* Bytes of a camera id, NUL-padded UTF-8. */
#define GRASSD_CAMERA_ID_LEN 32
/* Most grid cells a mask carries; only cols * rows are meaningful. */
#define GRASSD_MAX_CELLS 8192
/* Most polar bins; only bin_count are meaningful. */
#define GRASSD_MAX_BINS 1440

/* header.flags; no bit set means OK. */
#define GRASSD_FLAG_OK 0u
#define GRASSD_FLAG_DEGRADED (1u << 0)    /* some input missing or late; known parts valid */
#define GRASSD_FLAG_STALE (1u << 1)       /* older than its timeout: nothing in it is current */
#define GRASSD_FLAG_CAMERA_DOWN (1u << 2) /* a source camera is down or late */
#define GRASSD_FLAG_STOPPING (1u << 3)    /* the daemon's last message on this service */

/* grassd_freespace.kinds[i] */
#define GRASSD_BIN_UNKNOWN 0u    /* no fresh data: range is NaN; do not drive there */
#define GRASSD_BIN_OBSTACLE 1u   /* an obstacle (anything not verified as grass) at range */
#define GRASSD_BIN_VIEW_LIMIT 2u /* grass seen up to range, unknown beyond */
/* Only OBSTACLE and VIEW_LIMIT bins were seen; any other value (UNKNOWN, or one this header
 * does not define: a corrupt sample) is unseen, and not free. */
#define GRASSD_BIN_IS_SEEN(kind) ((kind) == GRASSD_BIN_OBSTACLE || (kind) == GRASSD_BIN_VIEW_LIMIT)

/* grassd_frame_header.format */
#define GRASSD_PIXEL_RGB8 1u

#define GRASSD_MASK_TYPE_NAME "grassd::msg::Mask"
#define GRASSD_FREESPACE_TYPE_NAME "grassd::msg::Freespace"
#define GRASSD_FRAME_HEADER_TYPE_NAME "grassd::msg::FrameHeader"

typedef struct grassd_header {
    uint32_t version;              /* GRASSD_FORMAT_VERSION of the publisher */
    uint32_t flags;                /* GRASSD_FLAG_* */
    uint64_t sequence;             /* +1 per sample on this service; a gap = samples not
                                      received (overwritten, or a failed send) */
    uint64_t capture_monotonic_ns; /* source frame capture, CLOCK_MONOTONIC */
    uint64_t capture_realtime_ns;  /* the same instant, CLOCK_REALTIME */
    uint64_t publish_monotonic_ns; /* when this sample was published, CLOCK_MONOTONIC */
    uint64_t publish_realtime_ns;  /* the same instant, CLOCK_REALTIME */
    uint32_t camera_mask;          /* bit i: camera i (config order) contributed fresh data */
    uint32_t camera_index;         /* source camera of a per-camera message; UINT32_MAX if fused */
} grassd_header;

/* Per-camera grass mask on the block grid. Cell (col, row) is index row * cols + col and
 * covers pixels x in [col*stride, col*stride + block), y in [row*stride, row*stride + block). */
typedef struct grassd_mask {
    grassd_header header;
    uint8_t camera_id[GRASSD_CAMERA_ID_LEN];
    uint32_t image_width;
    uint32_t image_height;
    uint32_t block;
    uint32_t stride;
    uint32_t cols;
    uint32_t rows;
    uint32_t vote_threshold; /* about: grass is votes > vote_threshold (both rounded; read grass) */
    uint32_t reserved;
    uint8_t votes[GRASSD_MAX_CELLS]; /* grass probability, 0 = certainly not grass, 255 = grass */
    uint8_t grass[GRASSD_MAX_CELLS]; /* 1 = grass (drivable), 0 = obstacle or unknown */
} grassd_mask;

/* Fused 360-degree polar freespace. Bin i covers bearings
 * [angle_min + i*angle_increment, angle_min + (i+1)*angle_increment). */
typedef struct grassd_freespace {
    grassd_header header;
    float angle_min;       /* radians */
    float angle_increment; /* radians */
    uint32_t bin_count;
    uint32_t camera_count;
    float ranges[GRASSD_MAX_BINS];      /* m from the robot origin; NaN when UNKNOWN */
    float near_limits[GRASSD_MAX_BINS]; /* the whole bin is seen from here out; NaN if none */
    uint8_t kinds[GRASSD_MAX_BINS];     /* GRASSD_BIN_* */
} grassd_freespace;

/* User header of the optional frame service; the payload is height * stride bytes. */
typedef struct grassd_frame_header {
    grassd_header header;
    uint8_t camera_id[GRASSD_CAMERA_ID_LEN];
    uint32_t width;
    uint32_t height;
    uint32_t stride; /* bytes per row */
    uint32_t format; /* GRASSD_PIXEL_* */
} grassd_frame_header;

#ifdef __cplusplus
#define GRASSD_STATIC_ASSERT(cond, what) static_assert(cond, what)
#define GRASSD_ALIGNOF(type) alignof(type)
#else
#define GRASSD_STATIC_ASSERT(cond, what) _Static_assert(cond, what)
#define GRASSD_ALIGNOF(type) _Alignof(type)
#endif

GRASSD_STATIC_ASSERT(sizeof(grassd_header) == 56 && GRASSD_ALIGNOF(grassd_header) == 8, "grassd_header");
GRASSD_STATIC_ASSERT(offsetof(grassd_header, sequence) == 8, "grassd_header.sequence");
GRASSD_STATIC_ASSERT(offsetof(grassd_header, capture_monotonic_ns) == 16, "grassd_header.capture");
GRASSD_STATIC_ASSERT(offsetof(grassd_header, camera_mask) == 48, "grassd_header.camera_mask");
GRASSD_STATIC_ASSERT(sizeof(grassd_mask) == 16504 && GRASSD_ALIGNOF(grassd_mask) == 8, "grassd_mask");
GRASSD_STATIC_ASSERT(offsetof(grassd_mask, votes) == 120, "grassd_mask.votes");
GRASSD_STATIC_ASSERT(offsetof(grassd_mask, grass) == 120 + GRASSD_MAX_CELLS, "grassd_mask.grass");
GRASSD_STATIC_ASSERT(sizeof(grassd_freespace) == 13032 && GRASSD_ALIGNOF(grassd_freespace) == 8,
                     "grassd_freespace");
GRASSD_STATIC_ASSERT(offsetof(grassd_freespace, ranges) == 72, "grassd_freespace.ranges");
GRASSD_STATIC_ASSERT(offsetof(grassd_freespace, kinds) == 72 + 8 * GRASSD_MAX_BINS,
                     "grassd_freespace.kinds");
GRASSD_STATIC_ASSERT(sizeof(grassd_frame_header) == 104 && GRASSD_ALIGNOF(grassd_frame_header) == 8,
                     "grassd_frame_header");

#ifdef __cplusplus
/* For iceoryx2's C++ bindings, which read a payload's type name from IOX2_TYPE_NAME. Each adds
 * no member, so its layout is the C struct's. */
namespace grassd {
struct Mask : grassd_mask {
    static constexpr const char* IOX2_TYPE_NAME = GRASSD_MASK_TYPE_NAME;
};
struct Freespace : grassd_freespace {
    static constexpr const char* IOX2_TYPE_NAME = GRASSD_FREESPACE_TYPE_NAME;
};
struct FrameHeader : grassd_frame_header {
    static constexpr const char* IOX2_TYPE_NAME = GRASSD_FRAME_HEADER_TYPE_NAME;
};
static_assert(sizeof(Mask) == sizeof(grassd_mask), "grassd::Mask");
static_assert(sizeof(Freespace) == sizeof(grassd_freespace), "grassd::Freespace");
static_assert(sizeof(FrameHeader) == sizeof(grassd_frame_header), "grassd::FrameHeader");
} // namespace grassd
#endif

#endif /* GRASSD_MSG_H */
