# The C client of gripperd (libzmq). `make` installs libzmq3-dev with apt-get when zmq.h is
# missing (as root; CI runs as root), then builds with every warning an error.
CC      ?= gcc
CFLAGS  ?= -O2 -std=c11 -Wall -Wextra -Werror
ZMQ_H   ?= /usr/include/zmq.h

gripper_client: gripper_client.c | $(ZMQ_H)
	$(CC) $(CFLAGS) -o $@ $< -lzmq

$(ZMQ_H):
	apt-get update -qq && apt-get install -y -qq --no-install-recommends libzmq3-dev

.PHONY: clean
clean:
	rm -f gripper_client
