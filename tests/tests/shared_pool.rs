//! Two experiments submitted at once both finish, sharing the workers.

use poms_tests::{Server, submit, temp_dir, watch};

#[test]
fn two_experiments_share_two_workers() {
    let dir = temp_dir("shared-pool");
    let server = Server::start(&dir, "127.0.0.1:0", &[]);
    // Kept alive (killed on drop) until the end of the test.
    let _workers = server.connected_workers(&dir, 2);
    let first = submit(&server.url, "1200", "1", &[]);
    let second = submit(&server.url, "1200", "2", &[]);
    assert_ne!(first, second);
    for id in [&first, &second] {
        let (done, last) = watch(&server.url, id, &[]);
        assert!(done, "{id}: {last}");
        assert!(server.results.join(id).join("archive.csv").exists());
    }
    std::fs::remove_dir_all(&dir).ok();
}
