/* Runs the real Uno firmware (the BRIDGE_SIM_SERVO build) in simavr: an atmega328p at 16 MHz
 * whose UART0, the Uno's USB serial, is exposed on a pty. Prints "PTY <path>" once it is up, then
 * runs until the firmware stops, the process is signalled, or stdin closes (the parent is gone).
 * Usage: bridge_sim FIRMWARE.elf */
#include <poll.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "sim_avr.h"
#include "sim_elf.h"
#include "uart_pty.h"

static int parent_gone(void) {
	struct pollfd fd = {STDIN_FILENO, POLLIN, 0};
	char c;
	return poll(&fd, 1, 0) > 0 && read(STDIN_FILENO, &c, 1) <= 0;
}

int main(int argc, char **argv) {
	if (argc != 2) {
		fprintf(stderr, "usage: %s FIRMWARE.elf\n", argv[0]);
		return 2;
	}
	elf_firmware_t firmware;
	memset(&firmware, 0, sizeof firmware);
	if (elf_read_firmware(argv[1], &firmware)) {
		fprintf(stderr, "bridge_sim: cannot read %s\n", argv[1]);
		return 1;
	}
	strcpy(firmware.mmcu, "atmega328p");
	firmware.frequency = 16000000;
	avr_t *avr = avr_make_mcu_by_name(firmware.mmcu);
	if (!avr) return 1;
	avr_init(avr);
	avr_load_firmware(avr, &firmware);
	static uart_pty_t uart;
	uart_pty_init(avr, &uart);
	uart_pty_connect(&uart, '0');
	printf("PTY %s\n", uart.pty.slavename);
	fflush(stdout);
	for (unsigned long n = 0;; ++n) {
		int state = avr_run(avr);
		if (state == cpu_Done || state == cpu_Crashed) break;
		if ((n & 0xFFFF) == 0 && parent_gone()) break;
	}
	uart_pty_stop(&uart);
	return 0;
}
