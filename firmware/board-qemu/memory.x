/* mps2-an386 in QEMU 7.2: ssram1 at 0 (4 MiB) and ssram23 at 0x2000_0000 (4 MiB). */
MEMORY
{
  FLASH : ORIGIN = 0x00000000, LENGTH = 4M
  RAM   : ORIGIN = 0x20000000, LENGTH = 4M
}
