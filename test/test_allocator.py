import platform

from tadf_ros.allocator import keep_freed_memory


def test_glibc_keeps_freed_memory_for_reuse():
    """Every node, command and trainer process raises glibc's thresholds; elsewhere the call
    says it could not and changes nothing."""
    assert keep_freed_memory() is (platform.libc_ver()[0] == 'glibc')
