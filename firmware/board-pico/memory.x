/* RP2040 on a Raspberry Pi Pico: 2 MiB QSPI flash (the first 256 bytes hold the
   second-stage bootloader; the last 8 KiB, two 4 KiB sectors, the boot counter's log,
   src/bootlog.rs), 264 KiB SRAM. */
MEMORY {
    BOOT2 : ORIGIN = 0x10000000, LENGTH = 0x100
    FLASH : ORIGIN = 0x10000100, LENGTH = 2048K - 0x100 - 8K
    RAM   : ORIGIN = 0x20000000, LENGTH = 256K
}

EXTERN(BOOT2_FIRMWARE)

SECTIONS {
    .boot2 ORIGIN(BOOT2) :
    {
        KEEP(*(.boot2));
    } > BOOT2
} INSERT BEFORE .text;
