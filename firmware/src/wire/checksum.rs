//! The ARIA checksum (aria-protocol.md §2, step list under "Checksum").

/// Compute the ARIA checksum over `bytes` (ID through the end of DATA).
///
/// Consecutive pairs are summed as big-endian 16-bit words modulo 65536; an odd last byte
/// is XORed into the low byte, not added. The result is sent high byte first.
pub fn checksum(bytes: &[u8]) -> u16 {
    let mut pairs = bytes.chunks_exact(2);
    let mut acc: u16 = 0;
    for pair in &mut pairs {
        acc = acc.wrapping_add(u16::from_be_bytes([pair[0], pair[1]]));
    }
    if let [last] = pairs.remainder() {
        acc ^= u16::from(*last);
    }
    acc
}

#[cfg(test)]
mod test {
    use super::*;

    #[test]
    fn spec_workings() {
        // §2.1 "Checksum working" column.
        assert_eq!(checksum(&[0x00]), 0x0000);
        assert_eq!(checksum(&[0x01]), 0x0001);
        assert_eq!(checksum(&[0x04, 0x3B, 0x01, 0x00]), 0x053B);
        assert_eq!(checksum(&[0x0B, 0x3B, 0x2C, 0x01]), 0x373C);
        assert_eq!(checksum(&[0x15, 0x1B, 0x14, 0x00]), 0x291B);
        assert_eq!(checksum(&[0x0F, 0x2B, 0x02, 0x61, 0x62]), 0x11EE);
        assert_eq!(checksum(&[0x0F, 0x2B, 0x02, 0x61, 0x62, 0x00]), 0x738C);
        assert_eq!(checksum(&[]), 0);
    }

    #[test]
    fn sum_wraps() {
        assert_eq!(checksum(&[0xFF, 0xFF, 0x00, 0x02]), 0x0001);
    }
}
