//! Skipping a test whose prerequisite is missing, honestly: on a developer's machine it is
//! skipped with the reason printed; in CI (`CI` set, as `.ci/run` does), whose setup
//! (`scripts/setup-system`) provides the prerequisite, a missing one fails the test instead of
//! letting it pass unseen.

/// Call where the test would return early; returns only when not in CI.
pub fn skip_unless_ci(reason: &str) {
    let in_ci = std::env::var("CI").is_ok_and(|v| !v.is_empty() && v != "false" && v != "0");
    assert!(
        !in_ci,
        "{reason} (CI is set, and .ci/run's setup should have provided it)"
    );
    println!("SKIPPED: {reason}");
}
